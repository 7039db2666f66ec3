"""Operator styles: how a scripted demonstrator moves, waits and hesitates.

One script with jitter makes every demo look alike, so a policy can read elapsed time as a
clock. A style is one operator's habits, declared once here as a frozen `StyleSpec` and read
by every task's expert (`TaskEpisode.expert(data, rng, style)`):

- `original`: the script before styles existed, bit for bit (`--styles original`); not in
  the default mix, because some of its presses last 0.88 s and a 1 s-stride history window
  can miss them.
- `steady`: the original script with each press held at least 1 s (its hold range moved up
  by 0.2 s; every other draw, in order, is the original's).
- `quick`, `deliberate`: the other operators of the training mix (`TRAINING_MIX`, what
  `bpp-sim record` uses by default).
- `searcher` (`HELD_OUT`): for shifted evaluation only, never in the default mix.
- `dwell` (`ABLATION`): `steady` that waits 2.5-3.5 s above each button after releasing it,
  in a horizon 1.75 times the task's, so a keyframe's decision comes seconds after it: the
  pacing of the detection-latency ablation, never a default.

A feature a style does not use costs no random numbers: `chance(rng, 0)` and `chance(rng, 1)`
draw nothing, nor does `draw(rng, (a, a))`; that is what keeps `steady`'s draws, in order,
those of the original script.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from data_schemas.errors import BppError

#: A closed interval `(lo, hi)` drawn uniformly; `lo == hi` is a constant.
Range = tuple[float, float]


class UnknownStyleError(BppError, ValueError):
    """An operator style name that is not in `STYLES`."""


@dataclass(frozen=True)
class StyleSpec:
    """One operator's habits. Times in s, speeds in m/s, heights in m."""

    name: str
    summary: str
    # -- the password tasks (and the button in ingredient_insertion's pace)
    #: Wait for the fingers to close before the first move, s.
    start_s: Range
    #: The episode's travel pace, m/s (drawn once per episode).
    speed: Range
    #: Factor on the pace for each move toward a button.
    segment: Range
    #: Factor on the pace for the rise before a move between buttons.
    rise_pace: Range
    #: Extra height over the hover height when moving between buttons, m.
    lift: Range
    #: Hover (approach) height above a key cap, m.
    hover_above: float
    #: Sideways aiming error, standard deviation, m.
    aim_sd: float
    #: Chance and length of a hesitation above a button before pressing it.
    hesitate_p: float
    hesitate_s: Range
    #: Speed pushing a button down and letting it up, m/s.
    press_speed: Range
    release_speed: Range
    #: Hold at the bottom of a press, s (the button stays down a little longer).
    hold_s: Range
    #: Wait above a button after releasing it, s.
    dwell_s: Range
    #: Chance and length of an idle pause after a press's dwell, s. The operator knows the
    #: time limit and skips a pause that would leave less than `reserve_s` per press still
    #: to come (the style's slowest press, pauses aside).
    pause_p: float = 0.0
    pause_s: Range = (0.0, 0.0)
    reserve_s: float = 0.0
    #: Chance of an aborted approach before a move to another button: hover over a wrong
    #: button (never pressing it) for `abort_s`, then go on (skipped, like a pause, when
    #: time is short).
    abort_p: float = 0.0
    abort_s: Range = (0.0, 0.0)
    # -- drawer_search and ingredient_insertion
    #: Factor on the travel speeds (not on hooking, pulling or grasping).
    pace: float = 1.0
    #: Factor on looking and waiting holds (not on grip waits or the lemon-release linger).
    linger: float = 1.0
    #: Chance and length of a hesitation before hooking a drawer or grasping a lemon.
    reach_hesitate_p: float = 0.0
    reach_hesitate_s: Range = (0.0, 0.0)
    #: Chance of an aborted reach: start toward the other cabinet or another lemon, stop
    #: there for `abort_s`, then go on.
    reach_abort_p: float = 0.0
    #: Factor on the task's horizon in a recording with this style and in evaluating a
    #: policy trained on it: a pacing that waits longer needs more time to finish.
    horizon_scale: float = 1.0


ORIGINAL = StyleSpec(
    name="original",
    summary="the script before styles, bit for bit (presses 0.88-1.2 s)",
    start_s=(0.3, 0.6),
    speed=(0.25, 0.45),
    segment=(0.8, 1.2),
    rise_pace=(1.0, 1.0),
    lift=(0.02, 0.06),
    hover_above=0.035,
    aim_sd=0.004,
    hesitate_p=0.2,
    hesitate_s=(0.2, 0.6),
    press_speed=(0.12, 0.2),
    release_speed=(0.12, 0.2),
    hold_s=(0.8, 1.1),
    dwell_s=(0.55, 0.8),
)
#: The original script with presses held >= 1 s, so a 1 s-stride window sees every one.
STEADY = replace(
    ORIGINAL,
    name="steady",
    summary="the original script, presses held >= 1 s: even pace, hesitates now and then",
    hold_s=(1.0, 1.3),
)
QUICK = replace(
    STEADY,
    name="quick",
    summary="fast and low: short waits, low approach, never hesitates",
    start_s=(0.2, 0.35),
    speed=(0.5, 0.7),
    segment=(0.85, 1.15),
    lift=(0.005, 0.015),
    hover_above=0.02,
    hesitate_p=0.0,
    hesitate_s=(0.0, 0.0),
    press_speed=(0.18, 0.26),
    release_speed=(0.18, 0.26),
    hold_s=(1.0, 1.15),
    dwell_s=(0.25, 0.4),
    pace=1.2,
    linger=0.75,
)
DELIBERATE = replace(
    STEADY,
    name="deliberate",
    summary="careful: hesitates before every press, idle pauses of 1-3 s",
    start_s=(0.5, 0.9),
    speed=(0.35, 0.5),
    segment=(0.85, 1.15),
    lift=(0.02, 0.04),
    hesitate_p=1.0,
    hesitate_s=(0.25, 0.5),
    press_speed=(0.13, 0.18),
    release_speed=(0.16, 0.22),
    hold_s=(1.02, 1.2),
    dwell_s=(0.25, 0.4),
    pause_p=0.4,
    pause_s=(1.0, 3.0),
    reserve_s=3.7,
    pace=0.85,
    linger=1.3,
    reach_hesitate_p=0.6,
    reach_hesitate_s=(0.3, 0.8),
)
SEARCHER = replace(
    STEADY,
    name="searcher",
    summary="changes pace per move, hovers over wrong buttons, pauses 1.5-4 s",
    speed=(0.3, 0.45),
    segment=(0.65, 1.5),
    rise_pace=(0.65, 1.5),
    hesitate_p=0.3,
    hesitate_s=(0.3, 0.8),
    hold_s=(1.05, 1.35),
    dwell_s=(0.3, 0.5),
    pause_p=0.35,
    pause_s=(1.5, 4.0),
    reserve_s=4.2,
    abort_p=0.35,
    abort_s=(0.3, 0.7),
    linger=1.2,
    reach_hesitate_p=0.3,
    reach_hesitate_s=(0.3, 0.8),
    reach_abort_p=0.4,
)

#: Steady with a long wait after every press: the decision a keyframe informs (moving on to
#: the next button) comes 2.5-3.5 s later than in `steady`, so a detector latency of up to
#: ~3 s leaves the keyframe in time for it.
DWELL = replace(
    STEADY,
    name="dwell",
    summary="steady, then waits 2.5-3.5 s above each button after releasing it (latency ablation)",
    dwell_s=(2.5, 3.5),
    horizon_scale=1.75,
)

STYLES: dict[str, StyleSpec] = {
    s.name: s for s in (STEADY, QUICK, DELIBERATE, SEARCHER, ORIGINAL, DWELL)
}
#: The operators of a default recording (`bpp-sim record` without `--styles`).
TRAINING_MIX: tuple[str, ...] = ("steady", "quick", "deliberate")
#: Styles kept for shifted evaluation; never in `TRAINING_MIX`.
HELD_OUT: tuple[str, ...] = ("searcher",)
#: Styles that only reproduce old recordings (not a training operator, not a shift).
LEGACY: tuple[str, ...] = ("original",)
#: Pacings of an ablation (named with --styles, never a default).
ABLATION: tuple[str, ...] = ("dwell",)


def style_role(name: str) -> str:
    """What a style is for: "training mix", "held out", "legacy", "ablation" (or "")."""
    for role, names in (
        ("training mix", TRAINING_MIX),
        ("held out", HELD_OUT),
        ("legacy", LEGACY),
        ("ablation", ABLATION),
    ):
        if name in names:
            return role
    return ""


def known_styles() -> str:
    """`"steady, quick, deliberate, searcher (held out), original (legacy), ..."`, for
    messages (the training mix untagged)."""
    tags = {n: f" ({style_role(n)})" for n in STYLES if n not in TRAINING_MIX and style_role(n)}
    return ", ".join(n + tags.get(n, "") for n in STYLES)


def recording_horizon_scale(styles: Sequence[str]) -> float:
    """The factor on the task's horizon for a recording in `styles`: the largest of theirs,
    so every episode of one recording (and the evaluation of its policy) has one horizon."""
    return max(get_style(s).horizon_scale for s in styles)


def get_style(name: str) -> StyleSpec:
    try:
        return STYLES[name]
    except KeyError:
        raise UnknownStyleError(
            f"unknown operator style {name!r}; known: {known_styles()}"
        ) from None


def parse_styles(text: str) -> tuple[str, ...]:
    """`"steady,quick"` -> `("steady", "quick")`; a name may repeat to weight the mix."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise UnknownStyleError(f"no operator style given; known: {known_styles()}")
    for n in names:
        get_style(n)
    return names


def style_for_seed(styles: Sequence[str], index: int) -> str:
    """The style of the `index`-th episode of a recording (0-based): round-robin."""
    if not styles:
        raise ValueError("style_for_seed needs at least one style")
    return styles[index % len(styles)]


def draw(rng: np.random.Generator, r: Range) -> float:
    """Uniform in `r`; a constant range draws nothing."""
    lo, hi = r
    return lo if lo == hi else rng.uniform(lo, hi)


def chance(rng: np.random.Generator, p: float) -> bool:
    """True with probability `p`; `p <= 0` and `p >= 1` draw nothing."""
    if p <= 0.0:
        return False
    if p >= 1.0:
        return True
    return bool(rng.random() < p)
