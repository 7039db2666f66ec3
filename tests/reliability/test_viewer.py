"""Reliability rows 7 and 9: a viewer save racing a labeler write on one sidecar, and the
review server's exposure (foreign Origins, share URLs, hostile episode names)."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import os
import random
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import pytest

from data_schemas import sidecar as sc
from tests.episode_factory import EpisodeSpec, write_episode
from tests.reliability.conftest import DENSE

pytestmark = pytest.mark.slow
TASK = "drawer_search"
SPEC = EpisodeSpec(duration_s=3.0, camera_hz=5.0, state_hz=10.0, size=16, events=((1.0, 2.0),))


# ---------------------------------------------------------------- row 7


def labeler_worker(episode: str) -> None:
    """The labeler side of row 7, in its own process: for each stdin line
    `<seed> <force 0|1>` run the engine's real `label_episode` (stub backend; a new seed
    changes the detector params, so every run relabels) and print one JSON line with the
    result and the revisions it loaded and wrote."""
    from data_schemas.tasks import get_task
    from labeler.engine import Labeler
    from labeler.records import LabelConfig
    from labeler.vlm import make_backend
    from labeler.vlm.base import BackendConfig

    task = get_task(TASK)
    path = Path(episode)
    seen: dict[str, Any] = {}
    real_load, real_save, real_over = sc.load_optional, sc.save, sc.overwrite

    def load_optional(p: Path) -> sc.Sidecar | None:
        got = real_load(p)
        seen["loaded"] = None if got is None else got.review.revision
        return got

    def save(p: Path, s: sc.Sidecar, expected: int | None) -> sc.Sidecar:
        out = real_save(p, s, expected)
        seen["wrote"] = out.review.revision
        return out

    def overwrite(p: Path, s: sc.Sidecar) -> sc.Sidecar:
        out = real_over(p, s)
        seen["wrote"] = out.review.revision
        return out

    # Observe (not replace) the engine's sidecar calls: the real functions still run.
    sc.load_optional, sc.save, sc.overwrite = load_optional, save, overwrite  # type: ignore[assignment]
    print("ready", flush=True)
    for line in sys.stdin:
        seed, force = (int(x) for x in line.split())
        backend = make_backend(
            "stub", BackendConfig(seed=seed, stub_signal=task.signal, stub_latency_s=0.002)
        )
        cfg = LabelConfig(task=task, rate_hz=task.rate_hz, force=bool(force), seed=seed)
        seen.clear()
        t0 = time.perf_counter()
        res = asyncio.run(Labeler(cfg, backend, None).label_episode(path, path.parent))
        print(
            json.dumps(
                {
                    "status": res.status,
                    "loaded": seen.get("loaded"),
                    "wrote": seen.get("wrote"),
                    "s": time.perf_counter() - t0,
                }
            ),
            flush=True,
        )


class _Worker:
    def __init__(self, episode: Path) -> None:
        code = "import sys; from tests.reliability.test_viewer import labeler_worker; "
        code += "labeler_worker(sys.argv[1])"
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code, str(episode)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONPATH": str(Path.cwd())},
        )
        assert self.proc.stdout is not None and self.proc.stdin is not None
        assert self.proc.stdout.readline().strip() == "ready"

    def send(self, seed: int, force: bool) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(f"{seed} {int(force)}\n")
        self.proc.stdin.flush()

    def result(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        assert line, "the labeler worker died"
        return json.loads(line)

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


@dataclass
class RaceStats:
    rounds: int = 0
    successes: int = 0  # writes that reported success, by either side, after the first
    stale: int = 0  # writers that loaded the revision the other one then replaced
    conflicts: int = 0  # ... of which saw SidecarConflict
    lost: list[str] = field(default_factory=list)
    wrong_rev: list[str] = field(default_factory=list)
    winners: dict[str, int] = field(default_factory=dict)
    final: int = -1
    temps: int = 0


def _race(tmp_path: Path, rounds: int, force: bool) -> RaceStats:
    """`rounds` times: the viewer session (this thread) reloads, edits and saves while the
    labeler worker (another process) relabels the same sidecar; start offsets are random."""
    from datetime import UTC, datetime

    from viewer.catalog import Catalog
    from viewer.frames import EpisodePool
    from viewer.session import Session

    root = tmp_path / "eps"
    ep = write_episode(root / "ep.mcap", "mcap", SPEC)
    path = sc.sidecar_path(ep, TASK)
    worker = _Worker(ep)
    rng = random.Random(7 + force)
    st = RaceStats(rounds=rounds)
    try:
        worker.send(1, False)
        first = worker.result()
        assert first["status"] == "labeled" and first["wrote"] == 0
        cat = Catalog([root], TASK)
        session = Session(cat, EpisodePool(), clock=lambda: datetime.now(UTC))
        session.open(cat.entries[0])
        durations: list[float] = [first["s"]]
        for r in range(rounds):
            on_disk = sc.load(path)
            if on_disk.human_reviewed:
                # What `bpp-label --force` leaves (unreviewed, history kept), so that the
                # labeler races again; a counted write outside the race.
                review = sc.Review("unreviewed", 0, on_disk.review.history)
                sc.overwrite(path, dataclasses.replace(on_disk, review=review))
                st.successes += 1
            window = sorted(durations)[len(durations) // 2]
            if rng.random() < 0.5:  # the viewer loads first and saves while the labeler works
                session.reload()
                worker.send(r + 2, force)
                time.sleep(rng.uniform(0, 1.2) * window)
            else:  # the labeler loads first; the viewer loads and saves while it works
                worker.send(r + 2, force)
                time.sleep(rng.uniform(0, 1.2) * window)
                session.reload()
            v_loaded = session.loaded_revision
            session.seek(rng.randrange(session.start_ns, session.end_ns))
            outcome = session.edit("add" if rng.random() < 0.7 else "accept")
            if outcome.kind == "refused":  # a keyframe is already there
                outcome = session.edit("accept")
            assert outcome.kind in ("saved", "conflict"), outcome
            res = worker.result()
            durations.append(res["s"])
            after = sc.load(path)
            v_ok = outcome.kind == "saved"
            l_ok = res["status"] in ("labeled", "incomplete")
            st.successes += v_ok + l_ok
            v_edit = None
            if v_ok:
                assert session.sidecar is not None
                v_edit = session.sidecar.review.history[-1]
                if session.sidecar.review.revision != (v_loaded or 0) + 1:
                    st.wrong_rev.append(
                        f"round {r}: viewer wrote {session.sidecar.review.revision}"
                    )
            if l_ok and res["wrote"] != res["loaded"] + 1:
                st.wrong_rev.append(f"round {r}: labeler wrote {res['wrote']} from {res['loaded']}")
            if res["status"] != "skipped" and v_loaded == res["loaded"]:
                # Both writers worked from the same revision: whoever came second is stale.
                st.stale += 1
                st.conflicts += (res["status"] == "conflict") + (outcome.kind == "conflict")
                if l_ok and v_ok and not force:
                    st.lost.append(f"round {r}: both saves from revision {v_loaded} succeeded")
            if v_edit is not None and v_edit not in after.review.history:
                st.lost.append(f"round {r}: the human save at revision {v_edit.revision} is gone")
            key = (
                "labeler skipped (reviewed)"
                if res["status"] == "skipped"
                else "both saved, one after the other"
                if v_ok and l_ok
                else f"viewer {'won' if v_ok else 'lost'}, labeler {'won' if l_ok else 'lost'}"
            )
            st.winners[key] = st.winners.get(key, 0) + 1
    finally:
        worker.close()
    st.final = sc.load(path).review.revision
    st.temps = sum(p.name.endswith(".tmp") for p in root.iterdir())
    return st


def test_row7_viewer_save_races_labeler_write(tmp_path: Path, record_figure) -> None:
    rounds = 1000 if DENSE else 120
    st = _race(tmp_path, rounds, force=False)
    ok = (
        not st.lost
        and not st.wrong_rev
        and st.conflicts == st.stale
        and st.final == st.successes
        and not st.temps
    )
    record_figure(
        7,
        f"viewer save vs labeler write, {rounds} rounds",
        f"{len(st.lost)} lost human edits; {st.conflicts}/{st.stale} stale writers saw "
        f"SidecarConflict; final revision {st.final} = {st.successes} successful writes after "
        f"the first; outcomes {st.winners}; {st.temps} temp files left",
        ok,
    )
    assert not st.lost, st.lost[:5]
    assert not st.wrong_rev, st.wrong_rev[:5]
    assert st.conflicts == st.stale
    assert st.final == st.successes
    assert not st.temps
    # Both orders happened (otherwise this measured no race).
    assert st.winners.get("viewer won, labeler lost", 0) > 0, st.winners
    assert st.winners.get("viewer lost, labeler won", 0) > 0, st.winners


def test_row7_forced_relabel_keeps_a_concurrent_human_save_in_history(
    tmp_path: Path, record_figure
) -> None:
    rounds = 100 if DENSE else 30
    st = _race(tmp_path, rounds, force=True)
    record_figure(
        7,
        f"bpp-label --force racing a viewer save, {rounds} rounds",
        f"{len(st.lost)} human saves missing from review.history afterwards; final revision "
        f"{st.final} = {st.successes} successful writes; outcomes {st.winners}",
        not st.lost and st.final == st.successes,
    )
    assert st.final == st.successes
    assert not st.lost, st.lost[:5]


# ---------------------------------------------------------------- row 9

_AUDIT: list[tuple[str, list[Any]]] = []


def _audit(event: str, args: tuple[Any, ...]) -> None:
    """Collect `open` paths and `socket.connect`/`socket.getaddrinfo` targets while a test
    watches (sys.addaudithook hooks cannot be removed, so they are filtered by _AUDIT)."""
    if not _AUDIT:
        return
    if event == "open" and isinstance(args[0], str | bytes | os.PathLike):
        for kind, seen in _AUDIT:
            if kind == "open":
                seen.append(os.fsdecode(args[0]))
    elif event in ("socket.connect", "socket.getaddrinfo"):
        target = args[1] if event == "socket.connect" else args[0]
        for kind, seen in _AUDIT:
            if kind == "net":
                seen.append(target)


sys.addaudithook(_audit)


@contextlib.contextmanager
def _watching() -> Iterator[tuple[list[str], list[Any]]]:
    opens: list[str] = []
    net: list[Any] = []
    _AUDIT.extend([("open", opens), ("net", net)])
    try:
        yield opens, net
    finally:
        _AUDIT.clear()


def _is_loopback_target(target: Any) -> bool:
    from viewer.security import is_loopback

    host = target[0] if isinstance(target, tuple) else target
    if isinstance(host, bytes):
        host = host.decode(errors="replace")
    # AF_UNIX paths (str) never leave the machine; None is getaddrinfo's "any".
    return host is None or (isinstance(host, str) and (is_loopback(host) or "/" in host))


def test_row9_viewer_exposure_against_one_running_app(tmp_path: Path, record_figure) -> None:
    import websockets.asyncio.client as ws_client

    from data_schemas.tasks import get_task
    from tests.support.review_episodes import CAMERA_MESSAGE, write_labeled
    from tests.viewer.test_catalog import HOSTILE_KEYS
    from tests.viewer.test_security import HOSTILE_VALUES, SUBPROTOCOL, _handshake
    from viewer.app import ReviewApp
    from viewer.catalog import Catalog
    from viewer.security import start_server

    root, outside = tmp_path / "eps", tmp_path / "outside"
    root.mkdir()
    outside.mkdir()
    write_labeled(root, "ep_a.mcap", seconds=2.0)
    write_labeled(root, "ep_b.mcap", seconds=2.0, answers="ny")
    evil, evil_sc = write_labeled(outside, "evil.mcap", seconds=2.0)
    os.symlink(evil, root / "link_out.mcap")  # an episode symlinked out of the root
    os.symlink(outside, root / "dir_out")  # a folder symlinked out of the root
    names = list(dict.fromkeys([*HOSTILE_KEYS, *HOSTILE_VALUES]))
    names += [f"{n} · unreviewed · 1 kf" for n in ("evil.mcap", "link_out.mcap", "../evil.mcap")]
    names += [str(evil), str(evil_sc), "dir_out/evil.mcap", "A" * 4096 + ".mcap"]
    outside_real = str(outside.resolve())

    with _watching() as (opens, net):
        server, stats = start_server("127.0.0.1", 0)
        app = ReviewApp(server, Catalog([root], TASK), get_task(TASK))
        port = server.get_port()
        try:
            own = f"http://127.0.0.1:{port}"
            foreign = [
                ("http://evil.example", None),
                (f"http://evil.example:{port}", None),
                (f"http://localhost:{port + 1}", None),
                (f"https://127.0.0.1:{port}.evil.example", None),
                ("null", None),
                (None, None),  # no Origin header
                (f"http://evil.example:{port}", f"evil.example:{port}"),  # DNS rebinding
                (own, f"evil.example:{port}"),
            ]
            got_own = asyncio.run(_handshake(port, own))
            refused = sum(asyncio.run(_handshake(port, o, h)) == "403" for o, h in foreign)

            async def client(seen: list[str]) -> None:
                async with ws_client.connect(
                    f"ws://127.0.0.1:{port}",
                    origin=own,  # type: ignore[arg-type]
                    subprotocols=[SUBPROTOCOL],
                    max_size=None,
                ) as c:
                    await c.send(msgspec.msgpack.encode(CAMERA_MESSAGE))
                    for _ in range(200):
                        if app.views:
                            break
                        await asyncio.sleep(0.05)
                    view = next(iter(app.views.values()))
                    for _ in range(200):
                        if view.session.entry is not None:
                            break
                        await asyncio.sleep(0.05)
                    await c.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
                    uuid = view.dropdown._impl.uuid
                    for value in names:
                        update = {"type": "GuiUpdateMessage", "uuid": uuid}
                        await c.send(
                            msgspec.msgpack.encode({**update, "updates": {"value": value}})
                        )
                    await asyncio.sleep(1.5)
                    entry = view.session.entry
                    seen.append(entry.key if entry else "")

            seen: list[str] = []
            asyncio.run(client(seen))
            share = server.request_share_url()
            tunnel = server._share_tunnel
        finally:
            app.stop()
            server.stop()
        outside_opens = [p for p in opens if os.path.realpath(p).startswith(outside_real)]
        connects = list(net)
        outbound = [t for t in connects if not _is_loopback_target(t)]
        sc.load(evil_sc)  # positive control: the watcher sees an open outside the root
        control = [p for p in opens if os.path.realpath(p).startswith(outside_real)]

    ok = (
        got_own == "open"
        and refused == len(foreign)
        and share is None
        and tunnel is None
        and stats.share_requests_refused == 2
        and not outbound
        and not outside_opens
        and seen == ["ep_a.mcap"]
    )
    record_figure(
        9,
        "viewer exposure, one running app",
        f"{refused}/{len(foreign)} foreign handshakes refused (own origin {got_own}); "
        f"{stats.share_requests_refused} share-URL requests refused, tunnel "
        f"{'none' if tunnel is None else 'OPEN'}, {len(outbound)} outbound connections "
        f"({len(connects)} loopback); {len(names)} hostile episode names: "
        f"{len(outside_opens)} files opened outside the given folders, tab still on "
        f"{seen[0] if seen else '?'}",
        ok,
    )
    assert got_own == "open"
    assert refused == len(foreign)
    assert share is None and tunnel is None and stats.share_requests_refused == 2
    assert not outbound, outbound
    assert len(names) >= 50
    assert not outside_opens, outside_opens[:5]
    assert seen == ["ep_a.mcap"]
    assert control, "the open() watcher must see a file opened outside the root"
    assert connects, "the connect watcher must see the loopback connections"
