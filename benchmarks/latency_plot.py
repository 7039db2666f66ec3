"""The latency plot: bpp's success against the detection latency Δ it was trained and
evaluated at, one line per pacing, beside the decision slack measured on the demos.

Each `--series` is a label, the slack (minimum and median, s; `benchmarks/perception_checks.py`)
and its cells: a bpp-eval JSON (Δ is the evaluation's detector latency; evaluations at the
same Δ pool, as two training seeds do) or a literal `DELTA:K/N` for a cell whose evaluation
is only in the docs. Prints the table with Wilson 95% intervals and writes the plot.

    python benchmarks/latency_plot.py --out docs/latency_plot.png \\
        --series "today's pacing, 16k steps" 1.70 2.41 RUN/bpp_long/eval_latency_default.json \\
                 RUN/bpp_d1_long/eval_latency_default.json ... \\
        --series "dwell, 8k steps" 4.26 4.83 0:13/50 3:8/50
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from trainer.evaluation.intervals import wilson


@dataclass(frozen=True)
class Series:
    label: str
    slack_min_s: float
    slack_median_s: float
    #: Δ (s) -> (successes, episodes), pooled over the cells at that Δ.
    cells: dict[float, tuple[int, int]]


def read_cell(cell: str) -> tuple[float, int, int]:
    """`DELTA:K/N`, or a bpp-eval JSON path -> (Δ s, successes, episodes)."""
    if not cell.endswith(".json"):
        delta, counts = cell.split(":")
        k, n = counts.split("/")
        return float(delta), int(k), int(n)
    doc = json.loads(Path(cell).read_text())
    results = doc["results"]
    wins = sum(bool(r["success"]) for r in results)
    return float(doc["detector"]["latency_s"]), wins, len(results)


def series(label: str, slack_min: str, slack_median: str, cells: list[str]) -> Series:
    pooled: dict[float, list[int]] = defaultdict(lambda: [0, 0])
    for c in cells:
        delta, k, n = read_cell(c)
        pooled[delta][0] += k
        pooled[delta][1] += n
    return Series(
        label,
        float(slack_min),
        float(slack_median),
        {d: (k, n) for d, (k, n) in sorted(pooled.items())},
    )


def table(all_series: list[Series]) -> str:
    """Markdown: one row per series and Δ, success with its Wilson 95% interval."""
    lines = [
        "| pacing | slack min / median | Δ | success [95% CI] | episodes |",
        "|---|---|---|---|---|",
    ]
    for s in all_series:
        for delta, (k, n) in s.cells.items():
            lo, hi = wilson(k, n)
            lines.append(
                f"| {s.label} | {s.slack_min_s:.2f} / {s.slack_median_s:.2f} s | {delta:g} s "
                f"| {k / n:.2f} [{lo:.2f}, {hi:.2f}] | {n} |"
            )
    return "\n".join(lines)


def plot(all_series: list[Series], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, s in enumerate(all_series):
        colour = f"C{i}"
        xs = list(s.cells)
        ys = [k / n for k, n in s.cells.values()]
        ci = [wilson(k, n) for k, n in s.cells.values()]
        err = [[y - lo for y, (lo, _) in zip(ys, ci, strict=True)],
               [hi - y for y, (_, hi) in zip(ys, ci, strict=True)]]  # fmt: skip
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, color=colour, label=s.label)
        # Where a keyframe starts to come after the decision it informs (min to median).
        ax.axvspan(s.slack_min_s, s.slack_median_s, color=colour, alpha=0.12)
    ax.set_xlabel("detection latency Δ, trained and evaluated, s")
    ax.set_ylabel("success (Wilson 95%)")
    ax.set_ylim(0, 1)
    ax.set_title("bpp against latency; shaded: decision slack, min to median")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--series",
        nargs="+",
        action="append",
        required=True,
        metavar="LABEL SLACK_MIN SLACK_MEDIAN CELL",
        help="a label, the slack minimum and median (s), then eval JSONs or DELTA:K/N cells",
    )
    ap.add_argument("--out", type=Path, default=Path("docs/latency_plot.png"))
    args = ap.parse_args(argv)
    for s in args.series:
        if len(s) < 4:
            ap.error(f"--series {' '.join(s)}: give a label, two slack values and a cell")
    all_series = [series(s[0], s[1], s[2], s[3:]) for s in args.series]
    print(table(all_series))
    plot(all_series, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
