"""Can the policy's conditioning path learn fixed_password_layout's lookup, and how fast?

The control task hands the policy the press count (oracle one-hot, 7) and where digits 1-4
sit (task vector, 4x9 one-hot); the next key is then a lookup: press c -> digit
PASSWORD[c] -> that digit's slot. Trained policies enter the three leading 1s and miss the
rest (docs/sim_table.md). Here an MLP of the policy's global-conditioning shape (Linear to
`--hidden`, SiLU, Linear to 64) plus a linear readout is trained on that lookup alone, with
cross-entropy on the slot, on the layouts of `--layouts` episodes (150: the gate budget's
demos), and scored on 500 unseen layouts. It separates "the conditioning cannot hold the
lookup" from "the denoising loss teaches it slowly".

    python benchmarks/layout_lookup_probe.py [--steps 16000] [--hidden 64,256]

Prints per-press held-out accuracy and the share of layouts with all seven right.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.tasks.fixed_password import PASSWORD, layout_vector  # noqa: E402


def lookup_data(rng: np.random.Generator, layouts: int) -> tuple[np.ndarray, np.ndarray]:
    """`layouts` random keypad layouts, one row per press: inputs (L*7, 7 + 36) float32
    [count one-hot, layout vector], targets (L*7,) int64 slot of the press's digit."""
    n = len(PASSWORD)
    x, y = [], []
    for _ in range(layouts):
        labels = [str(d) for d in rng.permutation(np.arange(1, 10))]
        lay = layout_vector(labels)
        for c in range(n):
            x.append(np.concatenate([np.eye(n, dtype=np.float32)[c], lay]))
            y.append(labels.index(PASSWORD[c]))
    return np.asarray(x, np.float32), np.asarray(y, np.int64)


def train_probe(
    hidden: int, steps: int, layouts: int, report: tuple[int, ...], seed: int = 0
) -> list[tuple[int, np.ndarray, float]]:
    """Train the probe; at each step in `report`: (step, per-press held-out accuracy (7,),
    share of held-out layouts with all seven presses right)."""
    import torch

    torch.set_num_threads(1)  # a small net: one thread is fastest and reproducible
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    xtr, ytr = (torch.from_numpy(a) for a in lookup_data(rng, layouts))
    xte, yte = (torch.from_numpy(a) for a in lookup_data(rng, 500))
    d_in = xtr.shape[1]
    net = torch.nn.Sequential(
        torch.nn.Linear(d_in, hidden), torch.nn.SiLU(), torch.nn.Linear(hidden, 64),
        torch.nn.Linear(64, 9),
    )  # fmt: skip
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)
    out = []
    for step in range(1, steps + 1):
        i = torch.randint(0, len(xtr), (32,))
        loss = torch.nn.functional.cross_entropy(net(xtr[i]), ytr[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step in report:
            with torch.no_grad():
                right = (net(xte).argmax(1) == yte).view(-1, len(PASSWORD))
            out.append((step, right.float().mean(0).numpy(), float(right.all(1).float().mean())))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=16000)
    p.add_argument("--hidden", default="64,256", help="hidden widths, comma-separated")
    p.add_argument("--layouts", type=int, default=150, help="training layouts (demos)")
    a = p.parse_args()
    report = tuple(s for s in (1000, 2000, 4000, 8000, 16000, a.steps) if s <= a.steps)
    print(f"| hidden | step | held-out accuracy, presses 1-7 ({PASSWORD}) | all seven |")
    print("|---|---|---|---|")
    for h in (int(v) for v in a.hidden.split(",")):
        for step, acc, all7 in train_probe(h, a.steps, a.layouts, tuple(sorted(set(report)))):
            cells = " ".join(f"{v:.2f}" for v in acc)
            print(f"| {h} | {step} | {cells} | {all7:.2f} |", flush=True)


if __name__ == "__main__":
    main()
