"""trainer/policy/chunk_policy.py: a `PolicyWrapper` passes config, reset, observe and act on to
the policy it wraps; the JPEG round trip of policy frames."""

from __future__ import annotations

import numpy as np

from trainer.policy.chunk_policy import PolicyWrapper, jpeg_roundtrip
from trainer.policy.observation import Observation


class Learned:
    """A stand-in for `LoadedPolicy` that records what it is asked."""

    def __init__(self) -> None:
        self.config = object()
        self.calls: list[tuple[str, object]] = []

    def reset(self, seed: int = 0) -> None:
        self.calls.append(("reset", seed))

    def observe(self, obs_images, t_s: float) -> None:
        self.calls.append(("observe", t_s))

    def act(self, obs: Observation) -> np.ndarray:
        self.calls.append(("act", obs))
        return np.full((4, 2), obs.t_s, np.float32)


def test_a_wrapper_passes_everything_on_to_the_policy_it_wraps():
    learned = Learned()
    w = PolicyWrapper(learned)  # type: ignore[arg-type]
    assert w.config is learned.config
    obs = Observation({"/cam": np.zeros((4, 4, 3), np.uint8)}, [0.0, 1.0], t_s=0.5)
    w.reset(3)
    w.observe(obs.images, 0.25)
    chunk = w.act(obs)
    assert learned.calls == [("reset", 3), ("observe", 0.25), ("act", obs)]
    assert chunk.shape == (4, 2) and float(chunk[0, 0]) == 0.5


def test_jpeg_round_trip_keeps_rgb_order_and_quality_0_passes_frames_through():
    y, x = np.mgrid[0:32, 0:32]
    # Channels that differ everywhere: a swap of R and B would move every pixel by ~100.
    img = np.stack([x * 8, y * 4, np.full_like(x, 200)], -1).astype(np.uint8)
    assert jpeg_roundtrip(img, 0) is img
    out = jpeg_roundtrip(img, 90)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert not np.array_equal(out, img)  # it did go through the codec
    assert np.abs(out.astype(int) - img.astype(int)).mean() < 4
