"""The DDIM sampler used in closed-loop evaluation: exact for an exact denoiser in either
parameterization, bounded when eps is imperfect."""

from __future__ import annotations

import torch

from trainer.policy.diffusion import X0_CLIP, Diffusion


def test_exact_eps_recovers_the_data_point():
    d = Diffusion(100, "epsilon")
    ab = d.alpha_bars
    c = torch.tensor([0.7, -1.2, 0.0])

    def eps_fn(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        a = ab[k].view(-1, 1, 1)
        return (x - a.sqrt() * c) / (1 - a).sqrt()

    x = d.sample(eps_fn, (2, 5, 3), 10, torch.Generator().manual_seed(0))
    assert torch.allclose(x, c.expand(2, 5, 3), atol=1e-3)


def test_a_slightly_wrong_eps_no_longer_explodes():
    d = Diffusion(100, "epsilon")

    def eps_fn(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        return torch.full_like(x, 0.05)  # a small, constant error

    raw = d.sample(eps_fn, (1, 8, 4), 10, torch.Generator().manual_seed(0), clip_x0=None)
    clipped = d.sample(eps_fn, (1, 8, 4), 10, torch.Generator().manual_seed(0))
    assert raw.abs().max() > 50  # the first step divides by sqrt(alpha_bar) ~ 5e-4
    assert clipped.abs().max() <= X0_CLIP + 1e-4


def test_exact_x0_recovers_the_data_point():
    d = Diffusion(100, "sample")
    c = torch.tensor([0.7, -1.2, 0.0])
    x = d.sample(lambda x, k: c.expand_as(x), (2, 5, 3), 10, torch.Generator().manual_seed(0))
    assert torch.allclose(x, c.expand(2, 5, 3), atol=1e-5)


def test_training_targets_follow_the_parameterization():
    x0, noise = torch.ones(1, 2, 1), torch.zeros(1, 2, 1)
    assert torch.equal(Diffusion(10, "sample").target(x0, noise), x0)
    assert torch.equal(Diffusion(10, "epsilon").target(x0, noise), noise)
