"""Table A of `benchmarks/sim_table.py --budget shift`: methods against shifted histories.

Pure helpers: seeds pooled into one success rate per method, the memoryless ceilings of
the password tasks, the pre-registered decision rule, and the markdown table. The rule was
fixed before any shifted evaluation was run, and is printed
with the table:

- *reproduced*: bpp - naive >= 0.15 on both shifts, with separated 95% intervals, while
  |bpp - naive| < 0.15 in distribution;
- *refuted at this scale*: naive >= bpp - 0.05 on both shifts;
- otherwise *inconclusive*.
"""

from __future__ import annotations

import itertools
import math
import re
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from trainer.evaluation.intervals import wilson

if TYPE_CHECKING:
    from sim.tasks.password import PasswordEpisode

#: The shifts of Table A, in column order (trainer/evaluation/shifts.py).
SHIFTS = ("none", "handover", "freeze")
#: The decision rule's thresholds (success-rate differences).
MARGIN = 0.15
TIE = 0.05
RULE = (
    f"reproduced if bpp - naive >= {MARGIN} on both handover and freeze with separated 95% "
    f"intervals while |bpp - naive| < {MARGIN} in distribution; refuted at this scale if "
    f"naive >= bpp - {TIE} on both shifts; otherwise inconclusive"
)


@dataclass(frozen=True)
class Cell:
    """One method on one shift, pooled over its training seeds."""

    successes: int
    episodes: int
    score: float
    seeds: int

    @property
    def rate(self) -> float:
        return self.successes / self.episodes if self.episodes else float("nan")

    @property
    def ci(self) -> tuple[float, float]:
        return wilson(self.successes, self.episodes)


def pool(evals: list[tuple[float, float, int]]) -> Cell:
    """One cell from the evaluations of a method's seeds: (success_rate, score, episodes)
    each; successes are summed, the score is the episode-weighted mean."""
    n = sum(e for _, _, e in evals)
    k = sum(round(r * e) for r, _, e in evals)
    score = sum(s * e for _, s, e in evals) / n if n else float("nan")
    return Cell(k, n, score, len(evals))


def verdict(naive: dict[str, Cell], bpp: dict[str, Cell]) -> str:
    """The pre-registered rule on pooled cells keyed by shift name."""
    shifted = ("handover", "freeze")
    if any(s not in naive or s not in bpp for s in (*shifted, "none")):
        return "not measured"
    # Rates are k/n, so a gap of exactly 0.15 can come out as 0.1499999... in floating
    # point; rounding to 9 places lets the thresholds mean what the rule says.
    gaps = {s: round(bpp[s].rate - naive[s].rate, 9) for s in SHIFTS}
    separated = all(bpp[s].ci[0] > naive[s].ci[1] for s in shifted)
    if all(gaps[s] >= MARGIN for s in shifted) and separated and abs(gaps["none"]) < MARGIN:
        return "reproduced"
    if all(gaps[s] <= TIE for s in shifted):  # naive >= bpp - TIE
        return "refuted at this scale"
    return "inconclusive"


def task_passwords(task: str) -> tuple[list[str], str] | None:
    """The passwords sim task `task` asks for, each equally likely, and the digits of the
    buttons it has; None for a task without a password."""
    if task == "variable_password":
        from sim.tasks import variable_password as vp

        buttons = _buttons(vp.make)
        # Every digit of every password is drawn uniformly from the buttons.
        return ["".join(p) for p in itertools.product(buttons, repeat=vp.LENGTH)], buttons
    if task in ("fixed_password", "fixed_password_layout"):
        from sim.tasks import fixed_password as fp

        return [fp.PASSWORD], _buttons(fp.make)
    return None


def _buttons(make: Callable[[np.random.Generator], PasswordEpisode]) -> str:
    """The digits on a password task's buttons, from one of its episodes (a layout shuffles
    their places, never which digits there are)."""
    return "".join(sorted(make(np.random.default_rng(0)).labels))


def memoryless_ceilings(passwords: Sequence[str], digits: str) -> dict[str, float]:
    """What a policy without memory can reach in distribution on `passwords` (each equally
    likely; `digits`: the buttons there are; the hand hovers over the button it pressed
    last, so a memoryless policy knows the password and that button, not how many presses
    are done).

    `success_deterministic`: passwords whose presses follow from (button -> next) alone;
    `success_stochastic`: the best randomized policy (per state, the successors drawn in
    proportion to how often the password needs them); `score_deterministic`: the best
    deterministic policy's mean Hamming score, per password (a button outside the password
    can pay: over buttons 1-3, 12112 scores 4 of 5 only by pressing 3)."""
    det = sto = score = 0.0
    for pw in passwords:
        states = ["start", *pw[:-1]]
        need: dict[str, Counter[str]] = defaultdict(Counter)
        for s, nxt in zip(states, pw, strict=True):
            need[s][nxt] += 1
        det += all(len(c) == 1 for c in need.values())
        p = 1.0
        for c in need.values():
            n = sum(c.values())
            p *= math.prod((k / n) ** k for k in c.values())
        sto += p
        score += best_hamming(pw, digits) / len(pw)
    n = len(passwords)
    return {
        "success_deterministic": det / n,
        "success_stochastic": sto / n,
        "score_deterministic": score / n,
    }


def best_hamming(pw: str, digits: str) -> int:
    """The most positions of `pw` that a deterministic memoryless policy (a next button for
    the start and for each button) presses right. Depth-first over the press sequences such
    policies make: a button's successor is chosen when it is first left and then fixed;
    a branch that cannot beat the best so far is cut."""
    best = 0
    policy: dict[str, str] = {}

    def go(i: int, state: str, hits: int) -> None:
        nonlocal best
        if hits + len(pw) - i <= best:
            return
        if i == len(pw):
            best = hits
            return
        if state in policy:
            nxt = policy[state]
            go(i + 1, nxt, hits + (nxt == pw[i]))
            return
        for d in digits:
            policy[state] = d
            go(i + 1, d, hits + (d == pw[i]))
            del policy[state]

    go(0, "start", 0)
    return best


def _fmt(c: Cell | None) -> str:
    if c is None or not c.episodes:
        return "—"
    lo, hi = c.ci
    return f"**{c.rate:.2f}** [{lo:.2f}, {hi:.2f}] · {c.score:.3f}"


def markdown(
    table: dict[str, dict[str, Cell]],
    expert: dict[str, Cell],
    labels: dict[str, str],
    task: str,
) -> list[str]:
    """Table A's lines for one task: rows = runs (seeds pooled), columns = shifts."""
    head = "| run | seeds | " + " | ".join(f"`{s}`: success [95% CI] · score" for s in SHIFTS)
    lines = [head + " |", "|---|---|" + "---|" * len(SHIFTS)]
    lines.append(
        "| scripted expert (privileged state) | — | "
        + " | ".join(_fmt(expert.get(s)) for s in SHIFTS)
        + " |"
    )
    for run, cells in table.items():
        seeds = max((c.seeds for c in cells.values()), default=0)
        lines.append(
            f"| {labels.get(run, run)} | {seeds} | "
            + " | ".join(_fmt(cells.get(s)) for s in SHIFTS)
            + " |"
        )
    passwords = task_passwords(task)
    if passwords is not None:
        c = memoryless_ceilings(*passwords)
        lines += [
            "",
            f"Memoryless ceilings in distribution (`none`; no policy without memory can beat "
            f"them there): success "
            f"{c['success_deterministic']:.2f} deterministic, {c['success_stochastic']:.2f} "
            f"randomized; score {c['score_deterministic']:.3f} (best deterministic).",
        ]
    rule = verdict(table.get("naive", {}), table.get("bpp", {}))
    lines += ["", f"Pre-registered rule: {RULE}.", "", f"**Verdict: {rule}.**"]
    return lines


def markdown_data(table: dict[str, dict[str, Cell]], base_n: int) -> list[str]:
    """Table B's lines: rows = demo counts, columns = (method, shift). A run trained on the
    budget's own `base_n` demos is named by its method; others `METHOD_nN`."""
    # Only a trailing `_n<digits>` is a demo count: `bpp_nocount` is a run of bpp's own.
    counts = {int(c.group(1)) for r in table if (c := re.search(r"_n(\d+)$", r))}
    runs = sorted(counts | {base_n})
    cols = [(m, s) for m in ("naive", "bpp") for s in ("none", "handover")]
    lines = [
        "| demos | " + " | ".join(f"{m} `{s}`" for m, s in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for n in runs:
        cells = []
        for m, s in cols:
            name = m if n == base_n else f"{m}_n{n}"
            cells.append(_fmt(table.get(name, {}).get(s)))
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += ["", "One training seed per cell; bpp with oracle keyframes (the stub's)."]
    return lines
