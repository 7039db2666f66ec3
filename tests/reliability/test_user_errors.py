"""Reliability row 23: user errors are one line with the fix, before anything is sent; hostile
file names print escaped; repeated cameras, repeated episodes and dangling links."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from labeler.cli import main
from tests.reliability.helpers import TASK, fill, make_eps, openai_args, remount_read_only, tmpfs
from tests.support.vlm_servers import FakeOpenAIServer

BAD_FLAGS = [
    ("--rate", "nan"),
    ("--rpm", "0"),
    ("--rpm", "-1"),
    ("--rpm", "nan"),
    ("--rpm", "1e-9"),
    ("--timeout", "nan"),
    ("--timeout", "0"),
    ("--max-image-side", "0"),
    ("--stub-fpr", "2"),
    ("--poll-interval", "nan"),
]


def test_row23_bad_flags_are_one_line_before_any_request(
    tmp_path: Path, capsys, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 1)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cases = [list(f) for f in BAD_FLAGS] + [["--out", str(a_file)]]
    with FakeOpenAIServer() as srv:
        for flags in cases:
            rc = main([str(eps[0]), *openai_args(srv.url, tmp_path / "c.sqlite", *flags)])
            err = capsys.readouterr().err
            assert rc == 2, (flags, err)
            lines = err.strip().splitlines()
            assert len(lines) == 1 and flags[0] in lines[0], (flags, err)
            assert "internal error" not in err
        assert srv.request_count == 0
    record_figure(
        23,
        "bad flag values (--rate nan, --rpm 0/-1/nan/1e-9, --timeout nan/0, "
        "--max-image-side 0, --stub-fpr 2, --poll-interval nan, --out a file)",
        f"{len(cases)}/{len(cases)} refused up front: exit 2, one line naming the flag, 0 requests",
    )


def test_row23_read_only_dataset_and_full_out_disk_say_the_fix_before_sending(
    tmp_path: Path, capsys, record_figure
) -> None:
    with FakeOpenAIServer() as srv, tmpfs(4096) as ds:
        eps = make_eps(ds / "eps", 2)
        remount_read_only(ds)
        rc = main([str(ds / "eps"), *openai_args(srv.url, tmp_path / "c.sqlite")])
        err = capsys.readouterr().err
        assert rc == 1 and srv.request_count == 0
        lines = err.strip().splitlines()
        assert len(lines) == 2 and all("read-only; pass --out DIR" in x for x in lines)
        with tmpfs(64) as out:
            fill(out)
            rc = main(
                [str(ds / "eps"), *openai_args(srv.url, tmp_path / "c.sqlite", "--out", str(out))]
            )
            err2 = capsys.readouterr().err
            assert rc == 1 and srv.request_count == 0
            assert "disk holding" in err2 and "is full" in err2 and "internal error" not in err2
            assert not list(out.rglob("*.keyframes.json"))
        rc = main(
            [
                str(ds / "eps"),
                *openai_args(srv.url, tmp_path / "c.sqlite", "--out", str(tmp_path / "o")),
            ]
        )
        assert rc == 0
        assert all(sc.sidecar_path(e, TASK, tmp_path / "o", ds / "eps").exists() for e in eps)
    record_figure(
        23,
        "read-only dataset without --out; --out on a full disk",
        "read-only: one line per episode saying 'pass --out DIR'; full disk: 'the disk "
        "holding OUT is full' per episode, no partial sidecar, no internal error; 0 requests "
        "sent for either; with --out elsewhere both labeled",
    )


def test_row23_hostile_file_names_print_escaped(tmp_path: Path, capsys, record_figure) -> None:
    root = tmp_path / "eps"
    (src,) = make_eps(root, 1)
    names = ["red\x1b[31m.mcap", "two\nlines.mcap", os.fsdecode(b"latin\xff.mcap")]
    for n in names:
        shutil.copyfile(src, root / n)
    rc = main([str(root), "--task", TASK, "-q"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "\x1b" not in out and "red\\x1b[31m.mcap" in out
    assert "two\\nlines.mcap" in out and "latin\\xff.mcap" in out
    table = out.split("\n\n")[0].splitlines()
    assert len(table) == 2 + 4  # header, rule, one line per episode
    record_figure(
        23,
        "file names with an ANSI escape, a newline and a non-UTF-8 byte",
        "all 3 labeled; the summary shows them escaped (\\x1b, \\n, \\xff), one table line each",
    )


def test_row23_repeats_and_dangling_links(tmp_path: Path, capsys, record_figure) -> None:
    root = tmp_path / "eps"
    eps = make_eps(root, 2)
    (root / "unfetched.mcap").symlink_to(root / ".git" / "annex" / "objects" / "xx")
    cam = "/cam_wrist/image/compressed"
    with FakeOpenAIServer() as srv:
        rc = main(
            [
                str(eps[0]),
                str(eps[0]),
                str(root / "." / eps[0].name),
                *openai_args(srv.url, None, "--camera", cam, "--camera", cam),
            ]
        )
        assert rc == 0
        per_request = {len(r.images) for r in srv.requests}
        sent = srv.request_count
    s = sc.load(sc.sidecar_path(eps[0], TASK))
    assert s.detector.cameras == (cam,) and per_request == {1} and sent == 4
    capsys.readouterr()
    rc = main([str(root), "--task", TASK, "-q"])
    err = capsys.readouterr().err
    assert rc == 1 and "unfetched.mcap: a symlink to a missing file" in err
    assert "git annex get" in err
    record_figure(
        23,
        "--camera X twice, the same episode named 3 ways, a dangling `*.mcap` symlink",
        f"1 image per request, {sent} requests for 4 queries (labeled once); the dangling "
        "link is one error line naming the fetch command, exit 1",
    )


@pytest.mark.parametrize("rpm", ["1", "30"])
def test_small_rpm_values_are_accepted(tmp_path: Path, rpm: str) -> None:
    eps = make_eps(tmp_path / "eps", 1)
    assert main([str(eps[0]), "--task", TASK, "-q", "--rpm", rpm, "--dry-run"]) == 0


def test_a_closed_stdout_pipe_is_no_traceback(tmp_path: Path) -> None:
    import subprocess
    import sys

    make_eps(tmp_path / "eps", 12)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    cmd = [sys.executable, "-m", "labeler.cli", str(tmp_path / "eps"), "--task", TASK]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # like `| head -0`
    err = proc.stderr.read().decode()
    proc.wait(60)
    assert "Traceback" not in err and "BrokenPipe" not in err
    assert proc.returncode == 1
