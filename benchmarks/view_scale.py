"""Review app at scale: open, edit and seek latency with many long episodes and several tabs.

Writes `--episodes` one-hour episodes (2 cameras at 1 Hz, 48x36 JPEG, /action at 5 Hz: one
episode written, the rest copies) each with a 1 Hz labeled sidecar (3,601 queries, ~0.5 MB),
starts the real server and app on 127.0.0.1 and connects `--tabs` WebSocket clients at once
(`tests.support.viewer_clients`: what a browser tab costs the server, without a browser).
Then, `--rounds` times, in tab r mod N, as viser's callback threads would:

- open: pick another episode (the dropdown's callback), timed to its return, and press
  "Accept episode" as soon as the switch has begun (edit after switch, timed to the
  sidecar being on disk: N then A);
- seek: move the slider (the slider callback), timed to the frames being flushed;
- edit: "Accept episode" in one thread, timed to the new sidecar being on disk (polled by
  inode), while every tab moves its slider at the same moment (seek after edit, timed the
  same way); as soon as it is on disk, the next tab accepts its episode too (timed the
  same way: a click that comes while the first edit's work is still going on).

"connect" is the time from a client's connection to its tab's first episode shown, all
tabs connecting at once. Sidecar reads count every open of a `*.keyframes.json` file (an
audit hook). The baseline, 1 episode x 1 tab, runs first in the same process.

    python benchmarks/view_scale.py [--episodes 100] [--tabs 3] [--rounds 30]
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas.sidecar import save, sidecar_path
from data_schemas.tasks import get_task
from tests.support.review_episodes import SEC, TASK, make_sidecar, write_episode
from tests.support.viewer_clients import connect_views
from viewer.app import ClientView, ReviewApp
from viewer.catalog import Catalog, Entry
from viewer.frames import FrameSource
from viewer.security import start_server

HOUR_S = 3600.0
_READS = [0]


def _audit(event: str, args: tuple[object, ...]) -> None:
    if event != "open" or not args or not isinstance(args[0], str | bytes | os.PathLike):
        return
    if os.fsdecode(args[0]).endswith(".keyframes.json"):
        _READS[0] += 1


def write_dataset(root: Path, n: int, seconds: float) -> None:
    """`n` episodes of `seconds` each (copies of one), each with its own labeled sidecar."""
    root.mkdir(parents=True)
    first = write_episode(
        root / "ep_000.mcap", seconds, cam_hz=1.0, size=(48, 36), action_hz=5.0, distinct_frames=30
    )
    answers = "".join("y" if (k // 15) % 2 else "n" for k in range(int(seconds) + 1))
    for i in range(n):
        ep = root / f"ep_{i:03d}.mcap"
        if i:
            shutil.copyfile(first, ep)
        save(sidecar_path(ep, TASK), make_sidecar(SEC, SEC + round(seconds * SEC), answers), None)


@dataclass
class Samples:
    connect: list[float] = field(default_factory=list)
    open: list[float] = field(default_factory=list)
    seek: list[float] = field(default_factory=list)
    edit: list[float] = field(default_factory=list)
    edit_after_switch: list[float] = field(default_factory=list)
    seek_after_edit: list[float] = field(default_factory=list)
    reads_per_edit: list[int] = field(default_factory=list)  # sidecar opens / edits


def _timed_seek(view: ClientView, t_s: float, out: list[float]) -> None:
    t0 = time.perf_counter()
    view.request_seek(t_s)
    out.append(time.perf_counter() - t0)


def _press_accept(view: ClientView) -> None:
    """What a click on "Accept episode" does (an edit that is never refused)."""
    view.hotkey("accept")


def _start_edit(
    view: ClientView, sidecar: Path | None = None
) -> tuple[threading.Thread, int, Path, float]:
    """Press Accept in `view` (on another thread); `sidecar`: the file it will write (the
    sidecar of the episode shown unless given)."""
    if sidecar is None:
        assert view.session.entry is not None
        sidecar = view.session.entry.sidecar
    before = os.stat(sidecar).st_ino
    t0 = time.perf_counter()
    th = threading.Thread(target=_press_accept, args=(view,))
    th.start()
    return th, before, sidecar, t0


def _wait_on_disk(edit: tuple[threading.Thread, int, Path, float], out: list[float]) -> None:
    th, before, path, t0 = edit
    while os.stat(path).st_ino == before:
        if not th.is_alive() and os.stat(path).st_ino == before:
            raise RuntimeError(f"{path}: the edit returned without writing the sidecar")
        time.sleep(0.001)
    out.append(time.perf_counter() - t0)


def _edit_burst(views: list[ClientView], r: int, s: Samples, seconds: float) -> None:
    """An edit in tab r, every tab's slider moved at the same moment, and an edit in the
    next tab as soon as the first one is on disk (the same tab when there is one)."""
    first, second = views[r % len(views)], views[(r + 1) % len(views)]
    reads0 = _READS[0]
    edit = _start_edit(first)
    seekers = [
        threading.Thread(
            target=_timed_seek, args=(v, random.uniform(0, seconds), s.seek_after_edit)
        )
        for v in views
    ]
    for th in seekers:
        th.start()
    _wait_on_disk(edit, s.edit)
    edit2 = _start_edit(second)
    _wait_on_disk(edit2, s.edit)
    for th in (edit[0], edit2[0], *seekers):
        th.join()
    s.reads_per_edit.append((_READS[0] - reads0) // 2)


def _switch_then_accept(
    view: ClientView, entry: Entry, opening: threading.Event, s: Samples
) -> None:
    """Pick `entry` in `view` and press Accept as soon as the switch has begun (N then A):
    the accept waits for the rest of the switch, as a click on the page would."""
    opening.clear()

    def pick() -> None:
        t0 = time.perf_counter()
        view.open(entry)
        s.open.append(time.perf_counter() - t0)

    picker = threading.Thread(target=pick)
    picker.start()
    if not opening.wait(600):
        raise RuntimeError("the episode switch never began")
    _wait_on_disk(_start_edit(view, entry.sidecar), s.edit_after_switch)
    picker.join()


def measure(root: Path, tabs: int, rounds: int, seconds: float) -> Samples:
    s = Samples()
    server, _ = start_server("127.0.0.1", 0)
    catalog = Catalog([root], TASK)
    app = ReviewApp(server, catalog, get_task(TASK))
    opening = threading.Event()
    acquire = app.pool.acquire

    def observed_acquire(path: Path) -> FrameSource:  # observed, not replaced
        opening.set()
        return acquire(path)

    app.pool.acquire = observed_acquire  # type: ignore[method-assign]
    try:
        t0 = time.perf_counter()
        ready_at: list[float] = []
        app.on_view = lambda _v: ready_at.append(time.perf_counter() - t0)
        clients, views = connect_views(app, server.get_port(), tabs)
        s.connect = ready_at
        for i, v in enumerate(views):  # one episode per tab (all start on the first)
            if i:
                v.open(catalog.entries[i % len(catalog.entries)])
        rng = random.Random(0)
        for r in range(rounds):
            view = views[r % tabs]
            # an episode no other tab shows (their edits would conflict, not save)
            others = {v.session.entry for v in views if v is not view}
            entry = rng.choice([e for e in catalog.entries if e not in others])
            _switch_then_accept(view, entry, opening, s)
            _timed_seek(view, rng.uniform(0, seconds) + rng.random() * 0.5, s.seek)
            _edit_burst(views, r, s, seconds)
        for c in clients:
            c.close()
        return s
    finally:
        app.stop()
        server.stop()


def _p(xs: list[float], q: float) -> float:
    return float(np.percentile(np.array(xs) * 1e3, q)) if xs else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--tabs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=HOUR_S, help="length of each episode")
    args = ap.parse_args()
    sys.addaudithook(_audit)
    tmp = Path(tempfile.mkdtemp(prefix="bpp_view_scale_"))
    try:
        t0 = time.perf_counter()
        write_dataset(tmp / "one", 1, args.seconds)
        write_dataset(tmp / "many", args.episodes, args.seconds)
        print(
            f"data: {args.episodes} episodes of {args.seconds:.0f} s with 1 Hz sidecars "
            f"(written in {time.perf_counter() - t0:.1f} s)"
        )
        configs = [("1 episode x 1 tab (baseline)", tmp / "one", 1)]
        configs.append((f"{args.episodes} episodes x {args.tabs} tabs", tmp / "many", args.tabs))
        results = [(name, measure(root, n, args.rounds, args.seconds)) for name, root, n in configs]
        base = results[0][1]
        print()
        print(
            "| configuration | measure | samples | p50 ms | p95 ms | p95 vs baseline |\n"
            "|---|---|---:|---:|---:|---:|"
        )
        for name, s in results:
            measures = ("connect", "open", "seek", "edit", "edit_after_switch", "seek_after_edit")
            for what in measures:
                xs, bs = getattr(s, what), getattr(base, what)
                ratio = _p(xs, 95) / _p(bs, 95)
                label = "edit to disk" if what == "edit" else what.replace("_", " ")
                print(
                    f"| {name} | {label} | {len(xs)} | {_p(xs, 50):.1f} | {_p(xs, 95):.1f} | "
                    f"{ratio:.2f}x |"
                )
            print(
                f"| {name} | sidecar reads per edit | {len(s.reads_per_edit)} | "
                f"{np.median(s.reads_per_edit):.0f} | {max(s.reads_per_edit)} (max) | |"
            )
        big = results[-1][1]
        seek95 = max(_p(big.seek, 95), _p(big.seek_after_edit, 95))
        edit95 = _p(big.edit + big.edit_after_switch, 95)
        ok = edit95 <= 500 and seek95 <= 300
        print(
            f"\ngoal edit-to-disk p95 <= 500 ms and seek p95 <= 300 ms: edit {edit95:.0f} ms, "
            f"seek {seek95:.0f} ms -> {'met' if ok else 'NOT met'}"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
