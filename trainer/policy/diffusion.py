"""DDPM training objective, a DDIM sampler for inference, and EMA weights.

Schedule: squared-cosine betas (Nichol & Dhariwal), `steps` training steps. The denoiser
predicts either the noise (`epsilon`, Ho et al.) or the clean action chunk (`sample`, x0);
both are the same DDPM, differently parameterized. The sampler runs DDIM (eta = 0) over `n`
evenly spaced steps of the schedule.

Why `sample` is the default: with epsilon prediction the clean chunk enters the target only
through sqrt(alpha_bar), which is ~5e-4 at the noisiest step, so the gradient that teaches
the network to read its conditioning (task vector, keyframes) is weakest exactly where the
sampler decides which button to go for; measured on variable_password, an epsilon policy's
x0 moved by 0.024 action-std when the password changed (benchmarks/policy_probes.py).
Predicting x0 makes every noise level a regression onto the demonstrated chunk.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor, nn

from trainer.core.config import PREDICTIONS, Prediction


def cosine_alpha_bars(steps: int, max_beta: float = 0.999) -> Tensor:
    """Cumulative alpha products (steps,) float64 of the squared-cosine schedule."""

    def f(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - f((i + 1) / steps) / f(i / steps), max_beta) for i in range(steps)]
    return torch.cumprod(1 - torch.tensor(betas, dtype=torch.float64), 0)


#: Bound of the sampler's x_0 estimates, in normalized (z-scored) action units. The
#: squared-cosine schedule ends at alpha_bar ~2.4e-7 (100 steps), so the first DDIM step
#: divides by sqrt(alpha_bar) ~5e-4 and amplifies any eps error ~2000x: unclamped, an
#: undertrained policy's chunks came out tens of metres off. Demo actions lie within a few
#: standard deviations of their mean.
X0_CLIP = 5.0


class Diffusion:
    """Noise schedule and the two uses of it: training targets and sampling."""

    def __init__(self, steps: int = 100, prediction: Prediction = "sample") -> None:
        if prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, not {prediction!r}")
        self.steps = steps
        self.prediction = prediction
        self.alpha_bars = cosine_alpha_bars(steps).float()

    def target(self, x0: Tensor, noise: Tensor) -> Tensor:
        """What the denoiser is trained to output for clean `x0` noised with `noise`."""
        return x0 if self.prediction == "sample" else noise

    def add_noise(self, x0: Tensor, noise: Tensor, k: Tensor) -> Tensor:
        """q(x_k | x_0): x0, noise (B, ...) and integer steps k (B,) -> noisy (B, ...)."""
        ab = self.alpha_bars.to(x0.device)[k].view(-1, *([1] * (x0.dim() - 1)))
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def loss(self, pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
        """Masked MSE: pred/target (B, L, A), mask (B, L) bool -> scalar (0 if all masked)."""
        m = mask.to(pred.dtype)[..., None]
        se = (pred.float() - target) ** 2 * m
        return se.sum() / (m.sum() * target.shape[-1]).clamp(min=1)

    @torch.no_grad()
    def sample(
        self,
        model_fn: Callable[[Tensor, Tensor], Tensor],
        shape: tuple[int, ...],
        n: int,
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
        clip_x0: float | None = X0_CLIP,
    ) -> Tensor:
        """DDIM (eta = 0) with `n` steps. `model_fn(x_k, k (B,))` returns the denoiser's
        output (eps or x0, per `prediction`). Returns x_0 (shape).

        Each step's x_0 estimate is clamped to +-`clip_x0` (None: no clamp) and eps is
        re-derived from it, as DDIM samplers usually clip samples.
        """
        x = torch.randn(shape, generator=generator, device="cpu").to(device)
        ab = self.alpha_bars.to(device)
        ks = torch.linspace(self.steps - 1, 0, max(1, n)).round().long().tolist()
        for i, k in enumerate(ks):
            kk = torch.full((shape[0],), k, dtype=torch.long, device=device)
            out = model_fn(x, kk).float()
            a = ab[k]
            exact_eps = self.prediction == "epsilon" and clip_x0 is None
            x0 = out if self.prediction == "sample" else (x - (1 - a).sqrt() * out) / a.sqrt()
            if clip_x0 is not None:
                x0 = x0.clamp(-clip_x0, clip_x0)
            # eps consistent with the (clamped) x0; an unclamped eps prediction is used as is.
            eps = out if exact_eps else (x - a.sqrt() * x0) / (1 - a).sqrt().clamp(min=1e-8)
            a_prev = ab[ks[i + 1]] if i + 1 < len(ks) else torch.tensor(1.0, device=device)
            x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
        return x


class Ema:
    """Exponential moving average of a module's floating-point parameters and buffers.

    Decay warms up as min(decay, (1 + n) / (10 + n)) so early weights are not frozen in.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.decay = decay
        self.updates = 0
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        floats, src, other = [], [], []
        for k, v in model.state_dict().items():
            s = self.shadow[k]
            if s.dtype.is_floating_point:
                floats.append(s)
                src.append(v.detach())
            else:
                other.append((s, v))
        # One fused call per op instead of two per tensor (hundreds of small tensors).
        torch._foreach_lerp_(floats, src, 1 - d)
        for s, v in other:
            s.copy_(v)

    def copy_to(self, model: nn.Module) -> None:
        model.load_state_dict(self.shadow)
