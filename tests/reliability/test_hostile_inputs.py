"""Reliability rows 16, 17, 19 and 22: task names that are paths, sidecar modes under an
admin's umask/chmod/chgrp, query rates past the camera's frame rate (and the dry-run count),
FIFOs named like our files."""

from __future__ import annotations

import os
import stat
import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from data_schemas.errors import SidecarError, TaskError
from labeler.cli import main
from tests.episode_factory import EpisodeSpec
from tests.reliability.helpers import TASK, make_eps, openai_args
from tests.support.vlm_servers import FakeOpenAIServer


def run_bounded(fn: Callable[[], int], limit_s: float = 30.0) -> tuple[int | None, float]:
    """Run `fn` in a thread; (its result or None if still running after `limit_s`, seconds)."""
    out: list[int] = []
    t0 = time.monotonic()
    th = threading.Thread(target=lambda: out.append(fn()), daemon=True)
    th.start()
    th.join(limit_s)
    return (out[0] if out else None), time.monotonic() - t0


def files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


# ---------------------------------------------------------------- row 16

HOSTILE_NAMES = ["../../x", "a/b", "/abs", "..", "Pour", "pour.v2", "", "a b", "x" * 65]


def test_row16_task_names_are_safe_identifiers_never_paths(
    tmp_path: Path, capsys, record_figure
) -> None:
    root = tmp_path / "data" / "eps"
    eps = make_eps(root, 3)
    before = files_under(tmp_path)
    refused = 0
    for name in HOSTILE_NAMES:
        tf = tmp_path / "task.toml"
        tf.write_text(f'[task]\nname = "{name}"\nprompt = "Is a drawer open?"\n')
        rc = main([str(root), "--task-file", str(tf), "-q", "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err
        assert rc == 2, (name, err)
        assert len(err.strip().splitlines()) == 1 and "name" in err
        refused += 1
        with pytest.raises(TaskError):
            sc.sidecar_path(eps[0], name)
    assert files_under(tmp_path) - before == {tmp_path / "task.toml"}  # nothing written
    tf = tmp_path / "task.toml"
    tf.write_text('[task]\nname = "pour_v2"\nprompt = "Is it?"\nsignal = "drawer_open"\n')
    assert main([str(root), "--task-file", str(tf), "-q"]) == 0
    made = {sc.sidecar_path(e, "pour_v2") for e in eps}
    assert len(made) == 3 and all(p.exists() for p in made)
    record_figure(
        16,
        f"{len(HOSTILE_NAMES)} hostile task names (../../x, a/b, /abs, .., upper case, dots, "
        "empty, spaces, 65 chars)",
        f"{refused}/{len(HOSTILE_NAMES)} refused up front (exit 2, one line), 0 files "
        "written; sidecar_path refuses each too; a safe name labels 3 episodes into 3 "
        "distinct sidecars",
    )


# ---------------------------------------------------------------- row 17


def test_row17_sidecars_honour_the_umask_and_rewrites_keep_mode_and_group(
    tmp_path: Path, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 1)
    path = sc.sidecar_path(eps[0], TASK)
    modes = {}
    old = os.umask(0o002)
    try:
        assert main([str(eps[0]), "--task", TASK, "-q"]) == 0
        modes["umask 002"] = stat.S_IMODE(path.stat().st_mode)
        os.umask(0o077)
        path.unlink()
        assert main([str(eps[0]), "--task", TASK, "-q"]) == 0
        modes["umask 077"] = stat.S_IMODE(path.stat().st_mode)
        os.umask(0o022)
        os.chmod(path, 0o664)
        gid = 4242 if os.geteuid() == 0 else os.getgid()
        os.chown(path, -1, gid)
        assert main([str(eps[0]), "--task", TASK, "-q", "--force"]) == 0
        st = path.stat()
        modes["after --force"] = stat.S_IMODE(st.st_mode)
        gid_force = st.st_gid
        s = sc.load(path)
        sc.save(path, s, s.review.revision)  # the viewer's compare-and-swap save
        st = path.stat()
        modes["after a viewer save"] = stat.S_IMODE(st.st_mode)
        gid_save = st.st_gid
    finally:
        os.umask(old)
    assert modes == {
        "umask 002": 0o664,
        "umask 077": 0o600,
        "after --force": 0o664,
        "after a viewer save": 0o664,
    }
    assert gid_force == gid_save == gid
    record_figure(
        17,
        "sidecar modes: umask 002 / 077, then chmod 664 + chgrp and a --force and a viewer save",
        ", ".join(f"{k}: {v:o}" for k, v in modes.items()) + f"; group {gid} kept by both",
    )


# ---------------------------------------------------------------- row 19


def test_row19_rates_are_bounded_up_front_and_by_the_camera(
    tmp_path: Path, capsys, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 1)
    times = {}
    for rate in ("inf", "nan", "-1", "0"):
        rc, dt = run_bounded(partial(main, [str(eps[0]), "--task", TASK, "-q", "--rate", rate]))
        times[rate] = dt
        assert rc == 2 and dt < 10
        assert "--rate" in capsys.readouterr().err
    tf = tmp_path / "t.toml"
    tf.write_text('[task]\nname = "fast"\nprompt = "p"\nrate_hz = inf\n')
    assert main([str(eps[0]), "--task-file", str(tf), "-q"]) == 2
    assert "rate_hz" in capsys.readouterr().err
    for rate in ("1e9", "60", "7"):  # camera at 5 Hz
        rc, dt = run_bounded(
            partial(main, [str(eps[0]), "--task", TASK, "-q", "--rate", rate, "--dry-run"])
        )
        times[rate] = dt
        err = capsys.readouterr().err
        assert rc == 1 and dt < 10, err
        assert "above the camera frame rate" in err and "--rate 5 or less" in err
    assert main([str(eps[0]), "--task", TASK, "-q", "--rate", "5"]) == 0
    record_figure(
        19,
        "--rate inf / nan / -1 / 0, rate_hz = inf, --rate 1e9 / 60 / 7 on a 5 Hz camera",
        "all refused with one line naming the rate to use, each within "
        f"{max(times.values()):.2f} s (no plan built); --rate 5 labels",
    )


def test_row19_dry_run_counts_exactly_the_requests_sent(
    tmp_path: Path, capsys, record_figure
) -> None:
    # a 4 Hz camera queried at 5 Hz: some queries see the same frame as the one before
    spec = EpisodeSpec(duration_s=4.0, camera_hz=4.0, state_hz=10.0, size=16)
    eps = make_eps(tmp_path / "eps", 3, spec)
    cache = tmp_path / "c.sqlite"
    with FakeOpenAIServer() as srv:
        args = [str(eps[0].parent), *openai_args(srv.url, cache, "--rate", "5")]
        assert main([*args, "--dry-run"]) == 0
        out = capsys.readouterr().out
        line = next(x for x in out.splitlines() if x.startswith("dry run:"))
        queries = int(line.split()[2])
        to_send = int(line.split("(")[1].split()[0])
        assert srv.request_count == 0
        assert main(args) == 0
        sent = srv.request_count
    assert to_send < queries  # repeated frames are asked once
    assert sent == to_send
    record_figure(
        19,
        "dry run vs real run, 4 Hz camera at 5 Hz (repeated frames), 3 episodes",
        f"dry run: {queries} queries, {to_send} to send; the run sent {sent}",
    )


# ---------------------------------------------------------------- row 22 (labeler side)


def test_row22_fifos_named_like_our_files_never_block(
    tmp_path: Path, capsys, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 3)
    fifo = sc.sidecar_path(eps[0], TASK)
    os.mkfifo(fifo)
    rc, dt = run_bounded(lambda: main([str(eps[0].parent), "--task", TASK, "-q"]))
    err = capsys.readouterr().err
    assert rc == 1 and dt < 20, err
    assert f"{fifo}: a FIFO, not a regular file" in err
    assert all(sc.load(sc.sidecar_path(e, TASK)).complete for e in eps[1:])
    # bpp-train reads sidecars with this same function (trainer/data/episodes.py, distill.py)
    with pytest.raises(SidecarError, match="a FIFO"):
        sc.load(fifo)
    task_fifo = tmp_path / "task.toml"
    os.mkfifo(task_fifo)
    rc2, dt2 = run_bounded(lambda: main([str(eps[1]), "--task-file", str(task_fifo), "-q"]))
    assert rc2 == 2 and dt2 < 10
    assert "not a regular file" in capsys.readouterr().err
    rc3, _ = run_bounded(lambda: main([str(eps[0]), "--task", TASK, "-q", "--force"]))
    assert rc3 == 0 and stat.S_ISREG(fifo.stat().st_mode)  # --force replaces the FIFO
    record_figure(
        22,
        "FIFO named like a sidecar (bpp-label), FIFO as --task-file",
        f"bpp-label: the FIFO's episode one line, the other 2 labeled, done in {dt:.2f} s; "
        f"task-file FIFO refused in {dt2:.2f} s (exit 2); --force replaces the FIFO",
    )
