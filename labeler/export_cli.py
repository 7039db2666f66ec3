"""`bpp-label export`: keyframes from sidecars into copies other tools read.

```
bpp-label export PATH... --task T --to lerobot|mcap --dest DIR [--out SIDECAR_DIR]
```

`--to lerobot` takes LeRobot dataset folders (or their `<dataset>/episode_NNNNNN` episodes)
and writes `DIR/<dataset name>/`, a copy with the `bpp_keyframe_<task>` column; MCAP, ROS
1/2 bag and ALOHA episodes found under one PATH folder become the new LeRobot v3.0 dataset
`DIR/<folder name>/` (videos, `action` and `observation.state` from the streams
`--action-topic/--proprio-topic/--camera` pick as bpp-train does, the same keyframe column
and events table; see `labeler.export_episodes`);
`--to mcap` writes each episode as `DIR/<path relative to PATH>.mcap` with a `/bpp/keyframes`
channel (see `labeler.export`). Sidecars are read next to the episodes, or under `--out`
as `bpp-label --out` wrote them. A sidecar must describe the episode's current bytes
(sha256); episodes without one are reported (LeRobot: exported with no keyframes marked).
A `--dest` inside a source folder is refused (the next `bpp-label` of that folder would
find the copies as episodes and pay to label them).

Exit status: 0 every episode exported with its keyframes; 1 some episode had no usable
sidecar or failed (the others are still written); 2 usage error.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal, TypeVar

from data_schemas.cli_flags import add_flags, command_parser, flag, flag_set, from_namespace
from data_schemas.errors import BppError
from data_schemas.tasks import get_task
from labeler.report import usage_error

# Readers and writers are imported after parsing, so `--help` answers at once.
if TYPE_CHECKING:
    from data_schemas import sidecar as sc
    from labeler.export import LabeledEpisode
    from labeler.export_episodes import Exported

PROG = "bpp-label export"
_SUFFIXES = (".mcap", ".bag", ".hdf5")
T = TypeVar("T")


@flag_set
class ExportFlags:
    """What `bpp-label export` was told."""

    #: episodes or folders (--to lerobot: LeRobot datasets or their episodes, or MCAP, bag
    #: and ALOHA episodes, each folder's as one new dataset; --to mcap: any readable episode)
    paths: tuple[Path, ...] = flag((), positional=True, nargs="+", metavar="PATH")
    #: task name the sidecars were labeled for; required
    task: str = flag("")
    #: TOML task file (default: none)
    task_file: Path | None = flag(None, metavar="FILE")
    #: output format: lerobot (a copy of each dataset with a bpp_keyframe_<task> column, no
    #: sidecars or lock files; other formats: a new LeRobot v3.0 dataset) or mcap (each
    #: episode with a /bpp/keyframes channel)
    to: Literal["lerobot", "mcap"] = flag("lerobot", required=True)
    #: output folder, outside the sources
    dest: Path = flag(Path(), required=True, metavar="DIR")
    #: where the sidecars are, as bpp-label --out wrote them (default: beside the episodes)
    out: Path | None = flag(None, metavar="SIDECAR_DIR")
    #: --to lerobot from MCAP, bags or ALOHA: the stream written as the action column, a
    #: topic or the format's own name, as bpp-train reads it (default: /action, else the
    #: one topic whose name contains 'action'; two such are refused)
    action_topic: str | None = flag(None, metavar="TOPIC")
    #: --to lerobot from MCAP, bags or ALOHA: the stream written as observation.state
    #: (default: /joint_states, else the one other JointState topic)
    proprio_topic: str | None = flag(None, metavar="TOPIC")
    #: --to lerobot from MCAP, bags or ALOHA: an image topic written as a video
    #: observation.images.<camera> (repeatable; default: every colour camera)
    camera: tuple[str, ...] = flag((), metavar="TOPIC")
    #: --to lerobot from MCAP, bags or ALOHA: video codec, as LeRobot encodes it (AV1 with
    #: libsvtav1, or H.264 with libx264; default: av1)
    video_codec: Literal["av1", "h264"] = flag("av1")


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        PROG,
        "Write keyframes from sidecars into LeRobot dataset copies (a per-frame "
        "column) or MCAP copies (a /bpp/keyframes channel and metadata).",
        version=False,
    )
    add_flags(p, ExportFlags)
    return p


def _sidecar(ep: Path, task: str, out: Path | None, root: Path) -> tuple[sc.Sidecar | None, str]:
    """The episode's sidecar, or None and why it cannot be used."""
    from data_schemas import sidecar as sc
    from data_schemas.hashing import episode_sha256

    path = sc.sidecar_path(ep, task, out, root)
    if not path.exists():
        return None, f"{ep}: no sidecar {path}; run `bpp-label {ep} --task {task}` first"
    side = sc.load(path)
    if side.episode.sha256 != episode_sha256(ep):
        return None, f"{path}: labels another version of {ep} (sha256); relabel it"
    return side, ""


def _sources_holding(dest: Path, paths: Sequence[Path]) -> list[Path]:
    """The folders among `paths` (searched folders, bag folders) that hold `dest`."""
    where = dest.resolve()
    return [p for p in dict.fromkeys(paths) if p.is_dir() and where.is_relative_to(p.resolve())]


def _refuse_dest_in_sources(
    dest: Path, paths: Sequence[Path], report: Callable[[str], None]
) -> list[Path]:
    """The source folders that hold `dest`, each reported once."""
    refused = _sources_holding(dest, paths)
    for src in refused:
        report(
            f"{dest}: inside the source folder {src}; pick a --dest outside it (the "
            f"next bpp-label {src} would read the copies as episodes)"
        )
    return refused


def _labeled(
    members: Sequence[tuple[Path, Path]],
    task: str,
    out: Path | None,
    report: Callable[[str], None],
) -> list[LabeledEpisode]:
    """`(episode, root)` pairs with their sidecars; one without a usable sidecar is
    reported and exported unmarked."""
    from labeler.export import LabeledEpisode

    labeled = []
    for ep, root in dict.fromkeys(members):
        side, why = _sidecar(ep, task, out, root)
        if side is None:
            report(f"{why} (exported with no keyframes marked)")
        labeled.append(LabeledEpisode(ep, side))
    return labeled


def _under_any(ep: Path, folders: Sequence[Path]) -> bool:
    where = ep.resolve()
    return any(where.is_relative_to(f.resolve()) for f in folders)


def _exporting(what: Path, report: Callable[[str], None], work: Callable[[], T]) -> T | None:
    """What `work` (the export of one episode, folder or dataset) returns, or None once its
    failure is reported as one line: an error of ours as it reads, a failure reading the
    source as "<what>: <reason>; not exported" (writing fails as ExportError, one of ours).
    The caller goes on with the next one, so one bad source never stops the others."""
    try:
        return work()
    except BppError as e:
        report(str(e))
    except OSError as e:
        report(f"{what}: {e.strerror or e}; not exported")
    return None


def _export_foreign(
    args: ExportFlags,
    task: str,
    groups: dict[Path, list[tuple[Path, Path]]],
    report: Callable[[str], None],
) -> int:
    """Each folder's MCAP, bag and ALOHA episodes as the LeRobot v3.0 dataset
    `--dest/<folder name>` (`labeler.export_episodes`). Returns the datasets written."""
    from data_schemas.progress import Progress
    from labeler.export_episodes import StreamFlags, export_episodes

    refused = _refuse_dest_in_sources(args.dest, list(groups), report)
    flags = StreamFlags(args.action_topic, args.proprio_topic, args.camera)
    written = 0
    for root, members in groups.items():
        if root in refused:
            continue

        def folder(root: Path = root, members: list[tuple[Path, Path]] = members) -> Exported:
            labeled = _labeled(members, task, args.out, report)
            with Progress(PROG, len(labeled), "episode") as bar:
                return export_episodes(
                    labeled,
                    task,
                    args.dest / root.name,
                    flags,
                    args.video_codec,
                    lambda path: bar.update(1, path.name),
                )

        done = _exporting(root, report, folder)
        if done is None:
            continue
        written += 1
        cams = ", ".join(f"{t} -> {k}" for t, k in done.cameras.items())
        print(
            f"{done.path}: {done.episodes} episodes, {done.frames} frames at {done.fps} fps, "
            f"{done.keyframes} keyframes (action {done.sources.action}, state "
            f"{done.sources.proprio}; {cams})"
        )
        for topic in done.slow_cameras():
            print(
                f"note: {topic} runs at {done.camera_hz[topic]:.3g} Hz: its frames repeat on "
                f"the {done.fps} fps rows (bpp-train on the export samples every row)"
            )
    return written


def main(argv: Sequence[str] | None = None) -> int:
    args = from_namespace(
        ExportFlags, build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    )
    from data_schemas.readers import discover_items
    from data_schemas.readers import lerobot_meta as lrmeta
    from labeler.export import export_lerobot, export_mcap

    if not args.task and not args.task_file:
        return usage_error(PROG, "--task is required (or --task-file)")
    try:
        task = get_task(args.task, args.task_file).name
    except BppError as e:
        return usage_error(PROG, str(e))
    problems = 0
    written = 0

    def report(msg: str) -> None:
        nonlocal problems
        problems += 1
        print(f"error: {msg}", file=sys.stderr)

    # Roots as `bpp-label` used them: the folder PATH an episode was found under.
    found = discover_items(args.paths)
    items: list[tuple[Path, Path]] = list(found.episodes)
    for msg in found.problems:
        report(msg)
    if args.to == "lerobot":
        datasets: dict[Path, list[tuple[Path, Path]]] = {}
        # Episodes of other formats, by the folder they were found under: one new dataset each.
        foreign: dict[Path, list[tuple[Path, Path]]] = {}
        for ep, root in items:
            parsed = lrmeta.parse_episode_path(ep)
            if parsed is None:
                foreign.setdefault(root, []).append((ep, root))
                continue
            datasets.setdefault(parsed[0], []).append((ep, root))
        if foreign:
            written += _export_foreign(args, task, foreign, report)
        for ds_root, members in datasets.items():

            def dataset(
                ds_root: Path = ds_root, members: list[tuple[Path, Path]] = members
            ) -> tuple[Path, int, int]:
                labeled = _labeled(members, task, args.out, report)
                out, n = export_lerobot(ds_root, task, labeled, args.dest)
                return out, len(labeled), n

            written_ds = _exporting(ds_root, report, dataset)
            if written_ds is None:
                continue
            written += 1
            out, n_episodes, n = written_ds
            print(f"{out}: {n_episodes} episodes, {n} keyframes")
    else:
        refused = _refuse_dest_in_sources(args.dest, args.paths, report)
        for ep, root in items:
            if refused and _under_any(ep, refused):
                continue

            def episode(ep: Path = ep, root: Path = root) -> tuple[Path, int] | None:
                side, why = _sidecar(ep, task, args.out, root)
                if side is None:
                    report(why)
                    return None
                rel = ep.relative_to(root) if ep.is_relative_to(root) else Path(ep.name)
                stem = rel.name.removesuffix(rel.suffix) if rel.suffix in _SUFFIXES else rel.name
                out = args.dest / rel.parent / f"{stem}.mcap"
                export_mcap(ep, side, out)
                return out, len(side.keyframes)

            one = _exporting(ep, report, episode)
            if one is None:
                continue
            written += 1
            print(f"{one[0]}: {one[1]} keyframes")
    if not written and not problems:
        print("bpp-label export: no episodes found", file=sys.stderr)
        return 1
    return 1 if problems else 0
