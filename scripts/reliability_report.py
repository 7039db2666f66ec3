"""Run the reliability suite and write docs/reliability.md from the figures it records.

python scripts/reliability_report.py            # dense: every truncation offset, more rounds
python scripts/reliability_report.py --sampled  # the CI-sized sweeps
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

ROWS = {
    1: (
        "truncation sweep",
        "100% one-line unreadable errors; 0 tracebacks, 0 sidecars, "
        "no labels from a partial prefix",
    ),
    2: ("single-bit flips", "a changed file is never reported as already labeled; no crash"),
    3: (
        "SIGKILL the labeler 20 times over a 50-episode run",
        "final sidecars identical to "
        "an uninterrupted run; extra requests <= kills x concurrency; parseable after every "
        "kill; no temp files",
    ),
    4: (
        "HTTP fault matrix on loopback",
        "retryable ones retried honoring Retry-After; 400 "
        "once; 401 stops with a key message; hangs cut at the timeout",
    ),
    5: ("429 storm, 30 s, concurrency 8", "no lockstep retries; 0 failed episodes"),
    6: (
        "adversarial answers",
        "0 wrong YES/NO; unparseable -> re-ask -> unknown; parser never raises",
    ),
    7: (
        "viewer save racing a labeler write",
        "0 lost human edits; the stale writer sees a conflict; revision = successful writes",
    ),
    8: ("sidecar fuzz", "only SidecarError; bad keyframe lists rejected; load(dump(x)) == x"),
    9: (
        "viewer exposure",
        "foreign handshakes refused; 0 outbound connections; 0 files "
        "opened outside the given folders",
    ),
    10: ("API-key canary, DEBUG logging", "the key appears 0 times anywhere"),
    11: (
        "checkpoint kill during save, 30 times",
        "the latest checkpoint always loads and verifies; 30/30 resumes",
    ),
    12: ("hostile checkpoints", "pickle and bogus safetensors refused; sentinel never created"),
    13: (
        "NaN in loss or batch, lr = 1e6",
        "detected within 1 step; distinct exit code; nothing non-finite saved",
    ),
    14: (
        "forced relabel of human-reviewed sidecars",
        "advice targets the one broken file; a forced relabel keeps each review (the old "
        "file beside it, its keyframes in review.history); the summary counts replaced reviews",
    ),
    15: (
        "response cache faults",
        "an unusable cache is refused before any request; a cache failing mid-run stops the "
        "run with every paid answer written; concurrent creation never 'database is locked'",
    ),
    16: ("task names", "only `[a-z][a-z0-9_]*` accepted, up front; no file written"),
    17: ("sidecar modes", "new sidecars honour the umask; rewrites keep mode and group"),
    18: (
        "SIGINT / SIGTERM mid-run",
        "one line, the summary, exit 130/143, answers kept; the same command resumes",
    ),
    19: (
        "query rate bounds and the dry-run count",
        "absurd rates refused at once, rates above the camera frame rate refused; the dry "
        "run's 'to send' equals the requests sent",
    ),
    20: (
        "viewer Host check on a wildcard bind",
        "a Host that does not name this server gets 403 on any bind",
    ),
    21: ("viewer bind errors", "an address that cannot be bound fails at once, naming it"),
    22: (
        "FIFOs named like our files",
        "never block bpp-label, a bpp-view tab or the sidecar reader bpp-train uses",
    ),
    23: (
        "user errors and smaller hostile cases",
        "one line with the fix, before anything is sent; names printed escaped; nothing "
        "paid twice; a dead server stops soon and names the cause",
    ),
    24: (
        "a save over a sidecar deleted and labeled again",
        "a viewer tab or a labeling run that loaded the old file gets a conflict in words; "
        "the new labels stay on disk",
    ),
    25: (
        "forced relabels of reviews",
        "every replaced review keeps its own backup; no backup name is ever used twice",
    ),
    26: (
        "many long episodes, several tabs",
        "sidecar reads per edit do not grow with episodes x tabs",
    ),
    27: (
        "bpp-train into a folder that holds a run",
        "refused without --resume, one line; checkpoints, metrics and config untouched",
    ),
    28: (
        "two bpp-train on one run folder",
        "a second trainer (new or --resume) is refused at once (a lock), one line; the first "
        "trains on",
    ),
    29: (
        "the trainer's lesser cases",
        "SIGTERM/SIGINT checkpoint and exit 143/130; full disk, a resume below the "
        "checkpoint's step and skipped episodes each get one true line",
    ),
    30: (
        "damaged or mismatched distilled detectors (--vlm detector)",
        "refused before any query, one line naming the file, the field and the fix",
    ),
    31: ("a FIFO in a detector folder", "refused at once, never waited on"),
    32: (
        "bpp-eval and MCAP export user errors",
        "one line before any rollout or write; nothing half-written left behind",
    ),
}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sampled", action="store_true", help="CI-sized sweeps")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "reliability.md")
    args = ap.parse_args()
    figures = Path(tempfile.mkstemp(suffix=".jsonl")[1])
    env = {**os.environ, "BPP_RELIABILITY_FIGURES": str(figures)}
    if not args.sampled:
        env["BPP_RELIABILITY_DENSE"] = "1"
    t0 = time.time()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-n",
            "2",
            "-p",
            "no:cacheprovider",
            "tests/reliability",
        ],
        cwd=ROOT,
        env=env,
    )
    wall = time.time() - t0
    by_row: dict[int, list[dict]] = defaultdict(list)
    for line in figures.read_text().splitlines():
        rec = json.loads(line)
        by_row[int(rec["row"])].append(rec)
    lines = [
        "# Reliability: what bpp survives",
        "",
        "Generated by `python scripts/reliability_report.py"
        + (" --sampled" if args.sampled else "")
        + f"` ({'sampled' if args.sampled else 'dense'} "
        f"sweeps, {wall / 60:.1f} min on this machine). Each row is a test in "
        "`tests/reliability/` that can fail; CI runs the sampled sizes.",
        "",
    ]
    for row, (what, criterion) in ROWS.items():
        recs = sorted(by_row.get(row, []), key=lambda r: r["case"])
        status = (
            "PASS"
            if recs and all(r["passed"] for r in recs)
            else "FAIL"
            if recs
            else "not measured"
        )
        lines += [f"## {row}. {what} — {status}", "", f"Criterion: {criterion}.", ""]
        if recs:
            lines += ["| case | figure | |", "|---|---|---|"]
            lines += [
                f"| {r['case']} | {r['figure']} | {'ok' if r['passed'] else 'FAIL'} |" for r in recs
            ]
            lines.append("")
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out} (pytest exit {proc.returncode})")
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
