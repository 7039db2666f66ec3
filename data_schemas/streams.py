"""Which streams of an episode are read: the action and proprio topics and the cameras.

`bpp-train` trains on them and `bpp-label export --to lerobot` writes them as the `action`
and `observation.state` columns and the camera videos. Names come from
`--action-topic T --proprio-topic T --camera T`, exactly as the
episode's topics or as its format names them (a LeRobot column `action`, an ALOHA HDF5 path
`/observations/qpos`: `data_schemas.episode.StreamNames`). Without a flag the rule is the
conventional topic (`/action`, `/joint_states`, which every reader maps its format's own
names onto), else the one candidate (a topic whose name contains "action"; a JointState
topic other than the actions); two candidates and no flag is refused with a line listing
them, never a guess. Every error is one line naming the file, in the format's own words,
with the flag that fixes it.

Runs saved before these choices were recorded hold `PER_EPISODE` ("") and keep the rule
they were trained with: per episode, the first candidate by name.
"""

from __future__ import annotations

from dataclasses import dataclass

from data_schemas.episode import JOINT_STATE, Episode
from data_schemas.errors import EpisodeError

ACTION_TOPIC = "/action"
PROPRIO_TOPIC = "/joint_states"
#: A saved run's topic field from before runs recorded it: picked per episode as then.
PER_EPISODE = ""
#: Names listed in one error line at most.
MAX_LISTED = 12


class AmbiguousStream(EpisodeError):
    """Two topics could be the actions (or joint states) and no flag says which: a choice
    for the user, so the run stops instead of skipping the episode."""


@dataclass(frozen=True)
class Role:
    """One vector stream a run needs: how it is called, its flag and its conventional topic."""

    what: str
    flag: str
    conventional: str
    why: str


ACTION = Role("the actions", "--action-topic", ACTION_TOPIC, "training needs recorded actions")
PROPRIO = Role("the joint states", "--proprio-topic", PROPRIO_TOPIC, "training needs joint states")


@dataclass(frozen=True)
class Sources:
    """The topics (as the reader names them) an episode's arrays are read from.

    `action`, `proprio`: vector topics; `cameras`: image topics in the model's order.
    """

    action: str
    proprio: str
    cameras: tuple[str, ...]


def vector_topics(ep: Episode) -> list[str]:
    """Topics with messages that may hold vectors: not images, not the sim ground truth."""
    return ep.vector_topics()


def candidates(ep: Episode, role: Role, exclude: str = "") -> list[str]:
    """The topics the default rule could take for `role`, sorted: the conventional topic
    alone when it has messages, else (actions) the vector topics whose name contains
    "action", (joint states) the JointState topics other than `exclude` (the actions)."""
    info = ep.topics.get(role.conventional)
    if info is not None and info.count:
        return [role.conventional]
    if role is ACTION:
        return [n for n in vector_topics(ep) if "action" in n]
    return [n for n in vector_topics(ep) if ep.topics[n].msgtype == JOINT_STATE and n != exclude]


def listing(ep: Episode, topics: list[str]) -> str:
    """`topics` in the format's own names, comma-separated (at most `MAX_LISTED`)."""
    names = [ep.own_name(t) for t in topics]
    more = f", ... ({len(names) - MAX_LISTED} more)" if len(names) > MAX_LISTED else ""
    return (", ".join(names[:MAX_LISTED]) or "none") + more


def _where(ep: Episode) -> str:
    return f" in {ep.names.home}" if ep.names.home else ""


def _nouns(ep: Episode) -> str:
    n = ep.names.noun
    return n[0].upper() + n[1:] + "s"


def pick_topic(
    ep: Episode, role: Role, given: str | None, exclude: str = "", from_run: bool = False
) -> str:
    """The topic of `role` in `ep`: `given` (a topic or the format's own name of one);
    None: the default rule, refusing two candidates; `PER_EPISODE`: the first candidate.
    `from_run`: `given` is what a trained run reads (bpp-eval), not a flag of this command.
    Raises `EpisodeError`, one line naming the file and the flag that fixes it."""
    nouns, flag = _nouns(ep), role.flag
    if given:
        topic = ep.find_topic(given)
        if topic is not None and topic in vector_topics(ep):
            return topic
        noun = ep.names.noun
        head = f"no {noun} {given}" if topic is None else f"{given} is not a vector {noun}"
        source = (
            f"the run's {role.what.removeprefix('the ')}, bpp-train {flag}" if from_run else flag
        )
        fix = (
            "Evaluate on recordings that have it, or train a run on these"
            if from_run
            else f"Fix {flag}"
        )
        return _raise(
            f"{ep.path}: {head} ({source}){_where(ep)}; {nouns.lower()} with vectors: "
            f"{listing(ep, vector_topics(ep))}. {fix}."
        )
    cands = candidates(ep, role, exclude)
    if not cands:
        wanted = ep.own_name(role.conventional)
        fix = "Add it or pass" if ep.names.noun == "column" else "Pass"
        return _raise(
            f"{ep.path}: no {wanted} {ep.names.noun}{_where(ep)}; {role.why}. {nouns} with "
            f"vectors: {listing(ep, [t for t in vector_topics(ep) if t != exclude])}. "
            f"{fix} {flag} {ep.names.metavar}."
        )
    if len(cands) > 1 and given is None:
        raise AmbiguousStream(
            f"{ep.path}: {len(cands)} {nouns.lower()} could be {role.what}: "
            f"{listing(ep, cands)}; pass {flag} with one of them"
        )
    return cands[0]


def _raise(message: str) -> str:
    raise EpisodeError(message)


def pick_cameras(ep: Episode, given: tuple[str, ...]) -> tuple[str, ...]:
    """`given` (the --camera flags, topics or the format's own names) as topics, checked
    against `ep`; none given: every colour camera. Raises `EpisodeError` with the fix."""
    if given:
        return tuple(ep.select_cameras((), given))
    cams = tuple(ep.image_topics())
    if not cams:
        every = ep.all_image_topics()
        raise EpisodeError(
            f"{ep.path}: no colour camera; image {ep.names.noun}s: {listing(ep, every)}"
            f" (others: {listing(ep, sorted(set(ep.topics) - set(every)))}). Pass --camera."
        )
    return cams


def pick_sources(
    ep: Episode, action: str | None, proprio: str | None, cameras: tuple[str, ...]
) -> Sources:
    """The run's sources as its first episode gives them: `cameras` as `pick_cameras`
    reads them, the vector topics as `pick_topic` picks them."""
    return episode_sources(ep, pick_cameras(ep, cameras), action, proprio)


def episode_sources(
    ep: Episode,
    cameras: tuple[str, ...],
    action: str | None,
    proprio: str | None,
    like: Sources | None = None,
    from_run: bool = False,
) -> Sources:
    """`ep`'s sources: `cameras` (topics) checked, the action and proprio topics picked by
    `pick_topic` (`from_run`: named by a trained run). `like`: the run's first episode's,
    which the picks must equal (unless a name is `PER_EPISODE`: old runs picked per
    episode). Raises `EpisodeError` naming the file, the difference and the flag."""
    missing = [c for c in cameras if c not in ep.all_image_topics()]
    if missing:
        raise EpisodeError(
            f"{ep.path}: camera {ep.own_name(missing[0])} not found; image "
            f"{ep.names.noun}s: {listing(ep, ep.all_image_topics())}. Fix --camera."
        )
    a = pick_topic(ep, ACTION, action, from_run=from_run)
    p = pick_topic(ep, PROPRIO, proprio, exclude=a, from_run=from_run)
    if like is not None:
        for role, got, want, name in (
            (ACTION, a, like.action, action),
            (PROPRIO, p, like.proprio, proprio),
        ):
            if got != want and name != PER_EPISODE:
                raise EpisodeError(
                    f"{ep.path}: {role.what} would come from {ep.own_name(got)}, the other "
                    f"episodes' from {want}; pass {role.flag}"
                )
    return Sources(a, p, cameras)
