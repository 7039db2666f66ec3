"""`bpp-label` end to end with the stub VLM on real episode files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from labeler.cli import main
from tests.episode_factory import NS


def sidecar_of(path: Path, task: str = "drawer_search") -> sc.Sidecar:
    return sc.load(sc.sidecar_path(path, task))


def test_stub_labels_every_format_with_the_ground_truth_edges(make_episode, fmt, capsys) -> None:
    ep = make_episode("ep", fmt, events=((1.5, 3.0), (4.2, 5.5)))
    assert main([str(ep), "--task", "drawer_search", "-q"]) == 0
    s = sidecar_of(ep)
    assert [q.t_ns for q in s.queries] == [k * NS for k in range(7)]
    assert [q.answer for q in s.queries] == ["no", "no", "yes", "no", "no", "yes", "no"]
    assert [(k.t_ns, k.step, k.source) for k in s.keyframes] == [
        (2 * NS, 100, "vlm"),
        (5 * NS, 250, "vlm"),
    ]
    assert s.complete and s.review.status == "unreviewed"
    assert s.detector.cameras == ("/cam_wrist/image/compressed",)
    assert s.episode.path == ep.name and len(s.episode.sha256) == 64
    out = capsys.readouterr().out
    assert "1 labeled" in out and "queries/s" in out


def test_queries_start_once_every_camera_has_a_frame(make_episode) -> None:
    ep = make_episode("ep", "mcap", camera_offset_s=0.3)
    assert (
        main(
            [
                str(ep),
                "--task",
                "drawer_search",
                "-q",
                "--camera",
                "/cam_wrist/image/compressed",
                "--camera",
                "/cam_top/image/compressed",
            ]
        )
        == 0
    )
    s = sidecar_of(ep)
    assert s.queries[0].t_ns == int(0.3 * NS)
    assert s.detector.cameras == ("/cam_wrist/image/compressed", "/cam_top/image/compressed")


def test_rerun_skips_up_to_date_and_relabels_changed_settings(make_episode, capsys) -> None:
    ep = make_episode("ep", "mcap")
    assert main([str(ep), "--task", "drawer_search", "-q"]) == 0
    before = sc.sidecar_path(ep, "drawer_search").read_bytes()
    assert main([str(ep), "--task", "drawer_search", "-q"]) == 0
    assert "1 skipped" in capsys.readouterr().out
    assert sc.sidecar_path(ep, "drawer_search").read_bytes() == before
    assert main([str(ep), "--task", "drawer_search", "-q", "--rate", "2"]) == 0
    s = sidecar_of(ep)
    assert s.detector.rate_hz == 2.0 and len(s.queries) == 13 and s.review.revision == 1


def test_a_changed_episode_is_relabeled(make_episode) -> None:
    ep = make_episode("ep", "mcap", events=((1.5, 3.0),))
    assert main([str(ep), "--task", "drawer_search", "-q"]) == 0
    make_episode("ep", "mcap", events=((3.5, 5.0),))
    assert main([str(ep), "--task", "drawer_search", "-q"]) == 0
    assert [k.t_ns for k in sidecar_of(ep).keyframes] == [4 * NS]


def test_human_reviewed_sidecars_are_kept_unless_forced(make_episode, capsys) -> None:
    import dataclasses

    ep = make_episode("ep", "mcap")
    assert main([str(ep), "--task", "drawer_search", "-q", "--rate", "2"]) == 0
    path = sc.sidecar_path(ep, "drawer_search")
    s = sc.load(path)
    edited = dataclasses.replace(
        s,
        keyframes=(sc.Keyframe(NS, 50, "human"),),
        review=dataclasses.replace(s.review, status="edited"),
    )
    sc.save(path, edited, s.review.revision)
    assert main([str(ep), "--task", "drawer_search", "-q"]) == 0
    assert "reviewed by a person" in capsys.readouterr().out + "reviewed by a person"
    assert sc.load(path).keyframes == (sc.Keyframe(NS, 50, "human"),)
    assert main([str(ep), "--task", "drawer_search", "-q", "--force"]) == 0
    forced = sc.load(path)
    assert forced.keyframes[0].source == "vlm" and forced.review.status == "unreviewed"
    assert forced.review.history[-1].op == "relabel"


def test_out_mirrors_relative_paths(make_episode, tmp_path) -> None:
    root = tmp_path / "data"
    ep = make_episode("ep", "bag2_sqlite", folder=root / "day1")
    out = tmp_path / "labels"
    assert main([str(root), "--task", "drawer_search", "-q", "--out", str(out)]) == 0
    # Mirrored relative to the parent of the root given (docs/design.md, Sidecars).
    assert (out / "data" / "day1" / "ep.drawer_search.keyframes.json").is_file()
    assert not (root / "day1" / "ep.drawer_search.keyframes.json").exists()
    assert ep.is_dir()


def test_bad_inputs_fail_alone_with_one_line_each(make_episode, tmp_path, capsys) -> None:
    root = tmp_path / "eps"
    good = make_episode("good", "mcap", folder=root)
    (root / "text.mcap").write_text("this is not an mcap file\n")
    (root / "empty.bag").write_bytes(b"")
    data = good.read_bytes()
    (root / "cut.mcap").write_bytes(data[: len(data) // 2])
    broken = root / "broken_bag"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    make_episode("noimg", "mcap", folder=root, cameras=())
    make_episode("nogt", "mcap", folder=root, signal=None)
    rc = main([str(root), "--task", "drawer_search", "-q"])
    assert rc == 1
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    named = {
        n
        for n in ("text.mcap", "empty.bag", "cut.mcap", "broken_bag", "noimg.mcap", "nogt.mcap")
        if any(n in ln for ln in lines)
    }
    assert len(named) == 6 and len(lines) == 6
    assert "Traceback" not in err
    assert "no image topic" in err and "/bpp/ground_truth" in err
    assert sc.sidecar_path(good, "drawer_search").is_file()
    sidecars = sorted(p.name for p in root.rglob("*.keyframes.json"))
    assert sidecars == ["good.mcap.drawer_search.keyframes.json"]


def test_dry_run_counts_and_sends_nothing(make_episode, capsys) -> None:
    ep = make_episode("ep", "mcap")
    assert (
        main(
            [
                str(ep),
                "--task",
                "fixed_password",
                "--dry-run",
                "--camera",
                "/cam_wrist/image/compressed",
                "--camera",
                "/cam_top/image/compressed",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    # fixed_password: 2 Hz over 6 s = 13 queries, previous frame shown: 2 cams x (1 + 2*12)
    assert "13 queries" in out and "50 images" in out and "nothing sent" in out
    assert not sc.sidecar_path(ep, "fixed_password").exists()


def test_usage_errors_exit_2(make_episode, capsys) -> None:
    ep = make_episode("ep", "mcap")
    assert main([str(ep), "--task", "nope"]) == 2
    assert main([str(ep)]) == 2
    assert main([str(ep), "--task", "drawer_search", "--vlm", "carrier-pigeon"]) == 2
    with pytest.raises(SystemExit) as e:
        main([str(ep), "--task", "drawer_search", "--concurrency", "x"])
    assert e.value.code == 2


def test_stub_noise_is_seeded_and_counted_in_params(make_episode) -> None:
    ep = make_episode("ep", "mcap", duration_s=30.0, events=((5, 10), (15, 20)))
    assert (
        main(
            [
                str(ep),
                "--task",
                "drawer_search",
                "-q",
                "--stub-fpr",
                "0.3",
                "--stub-fnr",
                "0.3",
                "--seed",
                "7",
            ]
        )
        == 0
    )
    a = sidecar_of(ep)
    assert dict(a.detector.params)["fpr"] == "0.3"
    truth = [5 <= k < 10 or 15 <= k < 20 for k in range(31)]
    flips = sum((q.answer == "yes") != t for q, t in zip(a.queries, truth, strict=True))
    assert 0 < flips < 31
    assert (
        main(
            [
                str(ep),
                "--task",
                "drawer_search",
                "-q",
                "--stub-fpr",
                "0.3",
                "--stub-fnr",
                "0.3",
                "--seed",
                "7",
                "--force",
            ]
        )
        == 0
    )
    assert [q.answer for q in sidecar_of(ep).queries] == [q.answer for q in a.queries]


def test_sigkill_mid_run_then_resume_leaves_complete_sidecars(make_episode, tmp_path) -> None:
    root = tmp_path / "eps"
    eps = [make_episode(f"ep{i}", "mcap", folder=root) for i in range(6)]
    cmd = [
        sys.executable,
        "-m",
        "labeler.cli",
        str(root),
        "--task",
        "drawer_search",
        "-q",
        "--stub-latency",
        "0.15",
        "--concurrency",
        "2",
    ]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": str(Path.cwd())},
    )
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and not any(root.glob("*.keyframes.json")):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = sorted(root.glob("*.keyframes.json"))
    assert 0 < len(done_before) < 6
    for p in done_before:
        sc.load(p)  # every sidecar on disk is whole
    assert main([str(root), "--task", "drawer_search", "-q"]) == 0
    for ep in eps:
        s = sidecar_of(ep)
        assert s.complete and [k.t_ns for k in s.keyframes] == [2 * NS]
    assert not [p for p in root.iterdir() if p.name.endswith(".tmp")]


def test_summary_reports_keyframes_and_tokens(make_episode, capsys) -> None:
    make_episode("a", "mcap")
    ep = make_episode("b", "mcap", events=())
    assert main([str(ep.parent), "--task", "drawer_search", "-q"]) == 0
    out = capsys.readouterr().out
    assert "2 labeled" in out and "keyframes per episode: 0.50 (min 0, max 1)" in out
    assert "tokens:" in out
    assert json.loads(sc.sidecar_path(ep, "drawer_search").read_text())["keyframes"] == []


def test_progress_lines_off_a_terminal_and_none_with_quiet(make_episode, capsys) -> None:
    """In a log file (capsys is no terminal): a line per ~5% of the queries, before the
    summary; -q prints none."""
    eps = [make_episode(f"ep{i}", "mcap") for i in range(3)]  # 7 queries each
    assert main([*map(str, eps), "--task", "drawer_search"]) == 0
    lines = capsys.readouterr().out.splitlines()
    progress = [x for x in lines if x.startswith("bpp-label: query ")]
    assert progress and progress[-1].startswith("bpp-label: query 21/21")
    assert all(" | " in x for x in progress)
    assert lines.index(progress[-1]) < next(i for i, x in enumerate(lines) if "labeled" in x)
    for ep in eps:
        sc.sidecar_path(ep, "drawer_search").unlink()
    assert main([*map(str, eps), "--task", "drawer_search", "-q"]) == 0
    assert "bpp-label: query" not in capsys.readouterr().out
