"""Fault sweeps over real episode files, shared by the reliability tests and
`scripts/reliability_report.py` (which runs them densely and writes docs/reliability.md).

Each sweep writes a small fixture episode, damages copies of it, labels every copy with
the real engine (stub VLM) in one run, and counts outcomes.
"""

from __future__ import annotations

import asyncio
import random
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from data_schemas import sidecar as sc
from data_schemas.tasks import get_task
from labeler.engine import Labeler
from labeler.records import EpisodeResult, LabelConfig
from labeler.vlm import make_backend
from labeler.vlm.base import BackendConfig
from tests.episode_factory import EpisodeSpec, Format, episode_path, write_episode

TASK = get_task("drawer_search")
#: A small but complete episode: every topic kind, several chunks' worth of messages.
SPEC = EpisodeSpec(duration_s=3.0, camera_hz=5.0, state_hz=10.0, size=16)


@dataclass
class SweepResult:
    """Outcomes of one sweep. `clean` counts copies handled exactly as required."""

    name: str
    total: int = 0
    clean: int = 0
    tracebacks: int = 0
    sidecars: int = 0
    labeled: int = 0
    failures: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.total > 0 and self.clean == self.total


def data_file(episode: Path) -> Path:
    """The file holding the messages (the episode itself, or a bag folder's storage file)."""
    if episode.is_file():
        return episode
    return next(p for p in sorted(episode.iterdir()) if p.name != "metadata.yaml")


def label_all(paths: Sequence[Path], force: bool = False) -> list[EpisodeResult]:
    backend = make_backend("stub", BackendConfig(stub_signal=TASK.signal))
    cfg = LabelConfig(task=TASK, rate_hz=TASK.rate_hz, concurrency=8, force=force, episode_window=8)
    return asyncio.run(Labeler(cfg, backend, None).run([(p, p.parent) for p in paths]))


def fixture(workdir: Path, fmt: Format) -> Path:
    return write_episode(episode_path(workdir, "fixture", fmt), fmt, SPEC)


def _one_line_error(r: EpisodeResult) -> bool:
    return (
        r.status == "failed"
        and "\n" not in r.message
        and "internal error" not in r.message
        and str(r.path) in r.message
    )


def truncation_offsets(size: int, dense: bool, sample: int, rng: random.Random) -> list[int]:
    """Offsets to cut at: the first and last `edge` bytes (headers, summaries, footers) plus
    `sample` random ones from the middle. Dense: 1 KiB edges and 1,500 random offsets."""
    edge, sample = (1024, 1500) if dense else (256, sample)
    edges = set(range(min(edge, size))) | set(range(max(0, size - edge), size))
    middle = [o for o in range(size) if o not in edges]
    return sorted(edges | set(rng.sample(middle, min(sample, len(middle)))))


def truncation_sweep(
    workdir: Path,
    fmt: Format,
    dense: bool = False,
    sample: int = 200,
    seed: int = 0,
    batch: int = 256,
) -> SweepResult:
    """Cut the episode's data file at each offset; every copy must fail with one line."""
    src = fixture(workdir / "src", fmt)
    size = data_file(src).stat().st_size
    res = SweepResult(f"truncation/{fmt}")
    offsets = truncation_offsets(size, dense, sample, random.Random(seed))
    for start in range(0, len(offsets), batch):
        chunk = offsets[start : start + batch]
        copies = []
        for off in chunk:
            dst = episode_path(workdir / "cut", f"cut_{off:07d}", fmt)
            if src.is_dir():
                shutil.copytree(src, dst)
            else:
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, dst)
            target = data_file(dst)
            with open(target, "r+b") as f:
                f.truncate(off)
            copies.append(dst)
        for r in label_all(copies):
            res.total += 1
            side = sc.sidecar_path(r.path, TASK.name)
            res.sidecars += side.exists()
            res.labeled += r.status in ("labeled", "incomplete")
            res.tracebacks += "Traceback" in r.message or "internal error" in r.message
            if _one_line_error(r) and not side.exists():
                res.clean += 1
            elif len(res.failures) < 5:
                res.failures.append(f"{r.path.name}: {r.status}: {r.message}")
        shutil.rmtree(workdir / "cut")
    return res


def bitflip_sweep(workdir: Path, fmt: Format, flips: int = 100, seed: int = 0) -> SweepResult:
    """Label the fixture, flip one bit of a copy, label again: never "up to date"."""
    rng = random.Random(seed)
    src = fixture(workdir / "src", fmt)
    res = SweepResult(f"bitflip/{fmt}")
    size = data_file(src).stat().st_size
    copies = []
    for i in range(flips):
        dst = episode_path(workdir / "flip", f"flip_{i:04d}", fmt)
        if src.is_dir():
            shutil.copytree(src, dst)
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
        copies.append(dst)
    # label pristine copies first, so each has a complete, current sidecar
    first = label_all(copies)
    assert all(r.status == "labeled" for r in first), [r.message for r in first][:3]
    for dst in copies:
        target = data_file(dst)
        pos = rng.randrange(size)
        with open(target, "r+b") as f:
            f.seek(pos)
            byte = f.read(1)[0]
            f.seek(pos)
            f.write(bytes([byte ^ (1 << rng.randrange(8))]))
    for r in label_all(copies):
        res.total += 1
        crashed = "internal error" in r.message or "Traceback" in r.message
        res.tracebacks += crashed
        up_to_date = r.status == "skipped"
        if not up_to_date and not crashed:
            res.clean += 1
            if r.status in ("labeled", "incomplete"):
                res.labeled += 1
                # a relabeled copy records the new file's hash
                s = sc.load(sc.sidecar_path(r.path, TASK.name))
                from data_schemas.hashing import episode_sha256

                if s.episode.sha256 != episode_sha256(r.path):
                    res.clean -= 1
        elif len(res.failures) < 5:
            res.failures.append(f"{r.path.name}: {r.status}: {r.message}")
    shutil.rmtree(workdir / "flip")
    return res
