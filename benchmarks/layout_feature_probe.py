"""Does a fixed_password policy's image encoder see the keypad layout? A linear probe.

On fixed_password the layout (which digit sits in which of the 9 slots) changes every
episode and is only in the pixels. A policy that enters the wrong digits either has image
tokens without the layout (perception) or has it and does not use it. For each run in
`--runs`, the first frame of an episode (the arm at home, nothing occluded; every camera,
JPEG round-tripped as in rollouts, resized as the policy resizes) goes through the run's
image encoders (`Policy.encode_frames`: its image tokens, `(n_spatial, d)` a camera); a
softmax probe per password digit (1-4) reads that digit's slot (9 classes) from them. The
probe is fit on `--fit` episodes (seeds from 0, the demos' layouts among them) and scored on
`--test` unseen ones (seeds from 100,000, the closed-loop test seeds). Beside each run, the
same encoders freshly initialised (seed 0), what random convolutional features already
carry, and the raw pixels, whether the frame holds the layout for a linear read. Chance
is 1/9 a digit, 1/3024 for all four.

    python benchmarks/layout_feature_probe.py \
        --runs runs/sim_table/gate/fixed_password/oracle_32k,RUN2,...

Prints a table: per camera and all cameras together, held-out accuracy per digit (mean
over 1-4) and the share of episodes with all four digits' slots right.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.tasks.fixed_password import PASSWORD_DIGITS, layout_vector  # noqa: E402
from sim.tasks.password import PasswordEpisode  # noqa: E402
from trainer.evaluation.feature_probe import fit_probe  # noqa: E402

if TYPE_CHECKING:
    from trainer.policy.loaded import LoadedPolicy
    from trainer.policy.model import Policy

SLOTS = 9
TEST_SEED = 100_000


def first_frames(
    run: Path, policy: LoadedPolicy, seeds: range
) -> tuple[list[dict[str, np.ndarray]], np.ndarray]:
    """The first frame of each episode in the run's scene (camera topic -> `(S, S, 3)
    uint8`, as the policy sees it) and the slots of digits 1-4, `(N, 4)` int."""
    from trainer.evaluation.evaluate import run_env
    from trainer.policy.chunk_policy import jpeg_roundtrip

    env = run_env(run, policy.config.task, policy.config.image_size)
    frames, slots = [], []
    try:
        for seed in seeds:
            obs = env.reset(seed=seed)
            frames.append({c: jpeg_roundtrip(obs.images[c], 90) for c in policy.config.cameras})
            episode = env.task_state
            assert isinstance(episode, PasswordEpisode)
            lay = layout_vector(list(episode.labels)).reshape(len(PASSWORD_DIGITS), SLOTS)
            slots.append(lay.argmax(1))
    finally:
        env.close()
    return frames, np.asarray(slots, np.int64)


def fresh_encoders(policy: LoadedPolicy) -> Policy:
    """A copy of the policy's network with its image encoders and projection re-initialised
    (seed 0): what random convolutional features carry."""
    import torch

    model = copy.deepcopy(policy.model)
    torch.manual_seed(0)
    for part in (*model.encoders, model.img_proj):
        for m in part.modules():
            reset = getattr(m, "reset_parameters", None)
            if callable(reset):
                reset()
    return model


def image_tokens(
    policy: LoadedPolicy, model: Policy, frames: list[dict[str, np.ndarray]]
) -> dict[str, np.ndarray]:
    """Camera topic -> `(N, n_spatial * d)` float32 image tokens of `model`'s encoders, the
    frames resized as `policy` resizes them."""
    import torch

    cams = policy.config.cameras
    with torch.no_grad():
        prepped = [policy._prep(f, "probe") for f in frames]
        batch = [torch.from_numpy(np.stack([p[c] for p in prepped])) for c in cams]
        toks = model.encode_frames(batch)
    return {c: t.flatten(1).numpy().astype(np.float32) for c, t in zip(cams, toks, strict=True)}


def pixels(frames: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Camera topic -> `(N, S * S * 3)` float32 raw pixels: whether the frame holds the
    layout at all, for a linear read."""
    return {c: np.stack([f[c].reshape(-1) for f in frames]).astype(np.float32) for c in frames[0]}


def probe_scores(
    x_fit: np.ndarray, y_fit: np.ndarray, x_test: np.ndarray, y_test: np.ndarray
) -> tuple[float, float]:
    """Held-out (mean accuracy over the digits, share with every digit right) of one softmax
    probe per digit; x `(N, F)`, y `(N, D)` slot indices."""
    right = np.stack(
        [
            fit_probe(x_fit, y_fit[:, i], SLOTS, l2=1e-2).predict(x_test) == y_test[:, i]
            for i in range(y_fit.shape[1])
        ],
        1,
    )
    return float(right.mean()), float(right.all(1).mean())


def report(runs: list[Path], fit: int, test: int) -> list[tuple[str, str, str, float, float]]:
    """(run, encoder: trained/fresh, camera or "all", digit accuracy, all-four share) rows."""
    rows = []
    from trainer.policy.loaded import load_policy

    for run in runs:
        policy = load_policy(run)
        f_fit, y_fit = first_frames(run, policy, range(fit))
        f_test, y_test = first_frames(run, policy, range(TEST_SEED, TEST_SEED + test))
        encoders: dict[str, Callable[[list[dict[str, np.ndarray]]], dict[str, np.ndarray]]] = {
            "trained": partial(image_tokens, policy, policy.model),
            "fresh (seed 0)": partial(image_tokens, policy, fresh_encoders(policy)),
            "pixels": pixels,
        }
        for enc, encode in encoders.items():
            a, b = encode(f_fit), encode(f_test)
            parts = {**{c.split("/")[1]: c for c in a}, "all": None}
            for name, cam in parts.items():
                xa = a[cam] if cam else np.concatenate(list(a.values()), 1)
                xb = b[cam] if cam else np.concatenate(list(b.values()), 1)
                acc, every = probe_scores(xa, y_fit, xb, y_test)
                rows.append((f"{run.parent.name}/{run.name}", enc, name, acc, every))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", required=True, help="fixed_password run folders, comma-separated")
    p.add_argument("--fit", type=int, default=1000, help="episodes the probe is fit on")
    p.add_argument("--test", type=int, default=300, help="unseen episodes it is scored on")
    a = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    rows = report([Path(r) for r in a.runs.split(",")], a.fit, a.test)
    print(f"fit on {a.fit} episodes, scored on {a.test} unseen; chance 0.11 a digit")
    print("| run | encoder | camera | slot accuracy, digits 1-4 | all four right |")
    print("|---|---|---|---|---|")
    for run, enc, cam, acc, every in rows:
        print(f"| {run} | {enc} | {cam} | {acc:.2f} | {every:.2f} |")


if __name__ == "__main__":
    main()
