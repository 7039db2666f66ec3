"""Does a policy's representation hold the task state? A linear probe of the press count.

The paper's Fig. 5 asks whether a history policy's features still encode the task state on
histories unlike its demonstrations. Here, for a password-task policy:

1. *Fit* on expert demos: a scripted operator of the training mix drives held-out
   episodes while the policy watches (its window fills, its detector runs) and is asked for
   a chunk every `every_s` seconds; each call's pooled features (`pooled_features`) are
   paired with the true press count (`fit_probe`, softmax regression).
2. *Score* the probe on features from other episodes (`ProbeSet`): more expert-driven
   episodes (in distribution), the policy's own rollouts, and shifted ones (handover,
   freeze, trainer/evaluation/shifts.py). Accuracy falling on the shifted sets while the
   policy's own in-distribution accuracy holds says the state is lost, not the probe.

Features: the mean of the policy's unpadded memory tokens (current frame, window or
keyframe tokens, proprio, task) and, when it has one, the global conditioning vector, from
the same inputs `act` builds. Labels: presses completed so far, `(N,)` int in 0..L.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.env import SimEnv
from trainer.core.batch import PolicyInput
from trainer.evaluation.probes import EXPERT_CHUNK, ExpertPolicy
from trainer.policy.chunk_policy import PolicyWrapper
from trainer.policy.loaded import LoadedPolicy
from trainer.policy.observation import Observation


def pooled_features(policy: LoadedPolicy, batch: PolicyInput) -> np.ndarray:
    """`(F,) float32`: mean unpadded memory token `(d,)`, then the global conditioning
    `(d,)` if the model has one (F = d or 2 d)."""
    import torch

    with torch.no_grad():
        memory, pad, cond = policy.model.observation(batch)
        keep = ~pad[0]
        parts = [memory[0][keep].mean(0)]
        if cond is not None:
            parts.append(cond[0])
        return torch.cat(parts).float().cpu().numpy()


@dataclass
class ProbeSet:
    """Features `(N, F)` and press counts `(N,)` collected from one kind of episode."""

    features: list[np.ndarray] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)

    def add(self, f: np.ndarray, label: int) -> None:
        self.features.append(f)
        self.labels.append(label)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.stack(self.features), np.asarray(self.labels, np.int64)


def _presses(env: SimEnv) -> int:
    return len(env.task_state.counter.pressed)  # type: ignore[attr-defined]


class Tap(PolicyWrapper):
    """The learned policy driving as usual, each `act` call's features recorded into
    `out` with the press count at that moment."""

    def __init__(self, env: SimEnv, learned: LoadedPolicy, out: ProbeSet) -> None:
        super().__init__(learned)
        self.env, self.out = env, out

    def act(self, obs: Observation) -> np.ndarray:
        chunk = self.learned.act(obs)
        assert self.learned.last_input is not None
        self.out.add(pooled_features(self.learned, self.learned.last_input), _presses(self.env))
        return chunk


class Shadow(Tap):
    """A scripted operator (`style`) drives in 0.1 s chunks; the learned policy watches
    and is asked for a chunk (discarded) every `every_s` s, its features recorded."""

    def __init__(
        self, env: SimEnv, learned: LoadedPolicy, style: str, out: ProbeSet, every_s: float = 0.5
    ) -> None:
        super().__init__(env, learned, out)
        self.every_s = every_s
        self.operator = ExpertPolicy(env, EXPERT_CHUNK, learned.config, style)
        self._next = 0.0

    def reset(self, seed: int = 0) -> None:
        super().reset(seed)
        self.operator.reset(seed)
        self._next = 0.0

    def act(self, obs: Observation) -> np.ndarray:
        assert obs.t_s is not None
        if obs.t_s >= self._next:
            super().act(obs)  # recorded; the operator's chunk is what runs
            self._next = obs.t_s + self.every_s
        elif self.config.history_len:
            self.learned.observe(obs.images, obs.t_s)
        return self.operator.act(obs)


@dataclass(frozen=True)
class LinearProbe:
    """Softmax regression on standardized features: `predict(x (N, F)) -> (N,)` labels."""

    mean: np.ndarray
    std: np.ndarray
    weights: np.ndarray  # (F + 1, C)

    def predict(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.mean) / self.std
        return np.argmax(np.c_[z, np.ones(len(z))] @ self.weights, axis=1)

    def accuracy(self, x: np.ndarray, y: np.ndarray) -> float:
        return float(np.mean(self.predict(x) == y)) if len(y) else float("nan")


def fit_probe(
    x: np.ndarray, y: np.ndarray, classes: int, l2: float = 1e-3, steps: int = 500
) -> LinearProbe:
    """Multinomial logistic regression by full-batch gradient descent (deterministic).

    x: `(N, F)` features; y: `(N,)` int labels in `0..classes-1`; `l2` on the weights."""
    mean, std = x.mean(0), x.std(0) + 1e-6
    z = np.c_[(x - mean) / std, np.ones(len(x))]
    onehot = np.eye(classes)[y]
    w = np.zeros((z.shape[1], classes))
    lr = 0.5
    for _ in range(steps):
        logits = z @ w
        p = np.exp(logits - logits.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        grad = z.T @ (p - onehot) / len(z) + l2 * np.r_[w[:-1], np.zeros((1, classes))]
        w -= lr * grad
    return LinearProbe(mean, std, w)
