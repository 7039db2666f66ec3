"""Reliability rows 30-32: distilled detectors that are damaged, made for another task or
camera set, or have a FIFO in their folder; and the lesser bpp-eval / MCAP export cases
(non-finite latency, an --out under a file, a full disk, a --dest inside the source).

Detectors here are real folders written by `save_detector` with an untrained tiny model
(what bpp-distill writes, minus the training), so each test builds one in milliseconds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from data_schemas import sidecar as sc
from data_schemas.tasks import get_task
from labeler.cli import main as label_main
from tests.episode_factory import EpisodeSpec, write_episode
from tests.formats_factory import write_keyframes
from tests.reliability.helpers import SPEC, TASK, make_eps, tmpfs
from trainer.distill.artifact import CONFIG, WEIGHTS, DetectorSpec, save_detector
from trainer.distill.model import PairClassifier

WRIST = "/cam_wrist/image/compressed"
REPO = Path(__file__).resolve().parents[2]
NS = 1_000_000_000


def make_detector(
    folder: Path, task: str = TASK, cameras: tuple[str, ...] = (WRIST,), width: int = 4
) -> Path:
    """A detector folder for `task` on `cameras` (16 px, resnet10 at `width`, untrained)."""
    t = get_task(task)
    spec = DetectorSpec(
        task=t.name,
        prompt_sha256=t.prompt_sha256,
        cameras=cameras,
        selectors=t.cameras,
        use_previous=t.use_previous,
        image_size=16,
        backbone="resnet10",
        width=width,
        rate_hz=t.rate_hz,
    )
    save_detector(folder, spec, PairClassifier(len(cameras), "resnet10", width))
    return folder


def edit_config(folder: Path, **fields: Any) -> None:
    obj = json.loads((folder / CONFIG).read_text())
    obj.update(fields)
    (folder / CONFIG).write_text(json.dumps(obj))  # NaN/Infinity as Python's json writes them


def label(ep: Path, det: Path) -> list[str]:
    return [str(ep), "--task", TASK, "--vlm", "distilled", "--model", str(det), "--no-cache", "-q"]


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and "internal error" not in err, err
    return lines[0]


# ---------------------------------------------------------------- row 30: damaged detectors

DAMAGE: list[tuple[str, Any]] = [
    ("threshold", math.nan),
    ("threshold", 50.0),
    ("threshold", -1.0),
    ("threshold", 1.0),
    ("threshold", math.inf),
    ("rate_hz", math.nan),
    ("rate_hz", 0),
    ("image_size", 0),
    ("width", 0),
    ("width", 10**9),
    ("cameras", []),
    ("task", "../etc"),
    ("prompt_sha256", "short"),
    ("weights_sha256", ""),
]


def test_row30_damaged_detector_json_is_refused_naming_file_field_and_fix(
    tmp_path: Path, capsys, record_figure
) -> None:
    ep = make_eps(tmp_path / "eps", 1)[0]
    good = make_detector(tmp_path / "good")
    assert label_main(label(ep, good)) == 0  # the undamaged detector labels the episode
    capsys.readouterr()
    refused = 0
    for i, (field, value) in enumerate(DAMAGE):
        det = make_detector(tmp_path / f"det{i}")
        edit_config(det, **{field: value})
        out = tmp_path / f"out{i}"
        rc = label_main([*label(ep, det), "--out", str(out)])
        line = one_line(capsys.readouterr().err)
        assert rc == 2, (field, value, line)
        assert str(det / CONFIG) in line and repr(field) in line, line
        assert "re-run bpp-distill" in line, line
        assert not out.exists() or not list(out.rglob("*.keyframes.json"))
        refused += 1
    record_figure(
        30,
        "damaged detector.json (threshold NaN/50/-1/1/inf, rate_hz NaN/0, image_size 0, "
        "width 0/10^9, no cameras, bad task name, bad hashes)",
        f"{refused}/{len(DAMAGE)} refused before labeling: exit 2, one line naming "
        "detector.json, the field and the fix; no sidecar",
    )


def test_row30_oversized_weights_file_is_refused_before_it_is_read(
    tmp_path: Path, capsys, record_figure
) -> None:
    ep = make_eps(tmp_path / "eps", 1)[0]
    det = make_detector(tmp_path / "det")
    size = 20 * 2**30  # 20 GiB, sparse: nothing is stored, but a whole read would need it
    os.truncate(det / WEIGHTS, size)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB
    rc = label_main(label(ep, det))
    grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and str(det / WEIGHTS) in line and str(size) in line, line
    assert "re-run bpp-distill" in line.lower(), line
    assert grown_mib < 1024, grown_mib  # never read whole
    record_figure(
        30,
        "a 20 GiB model.safetensors",
        f"refused from its size before reading: exit 2, one line; peak memory grew "
        f"{grown_mib:.0f} MiB",
    )


def test_row30_detector_for_another_task_or_prompt_is_refused(
    tmp_path: Path, capsys, record_figure
) -> None:
    from trainer.evaluation.online_detectors import DetectorError, DetectorSettings
    from trainer.evaluation.online_detectors import make_detector as make_online

    ep = make_eps(tmp_path / "eps", 1)[0]
    other = make_detector(tmp_path / "mug", task="mug_replacement")
    rc = label_main([*label(ep, other), "--out", str(tmp_path / "o1")])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "mug_replacement" in line and TASK in line, line
    assert "distill one for this task" in line, line
    reprompted = make_detector(tmp_path / "reprompted")
    edit_config(reprompted, prompt_sha256=hashlib.sha256(b"another prompt").hexdigest())
    rc = label_main([*label(ep, reprompted), "--out", str(tmp_path / "o2")])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "another prompt" in line and "distill one for this task" in line, line
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()
    # bpp-eval's online detector (--detector vlm --vlm distilled, here by its old name
    # detector) refuses it the same way.
    settings = DetectorSettings(name="vlm", vlm="distilled", model=str(other))
    with pytest.raises(DetectorError, match="distilled for task mug_replacement, not drawer"):
        make_online(settings, get_task(TASK))
    record_figure(
        30,
        "detector distilled for another task (bpp-label, bpp-eval) or another prompt",
        "3/3 refused before any query: one line naming both tasks and the fix "
        "(distill one for this task)",
    )


def test_row30_episode_without_the_detectors_cameras_says_which_and_no_rerun(
    tmp_path: Path, capsys, record_figure
) -> None:
    ep = make_eps(tmp_path / "eps", 1)[0]  # one wrist camera and a top camera
    det = make_detector(
        tmp_path / "two_wrists",
        cameras=("/left_wrist/image/compressed", "/right_wrist/image/compressed"),
    )
    rc = label_main(label(ep, det))
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = [ln for ln in err.splitlines() if "needs cameras" in ln]
    assert len(lines) == 1, err
    assert "/left_wrist/image/compressed" in lines[0] and WRIST in lines[0], lines[0]
    assert "run again" not in err and "retry" not in err, err
    assert not sc.sidecar_path(ep, TASK).exists()  # nothing to retry: no incomplete sidecar
    record_figure(
        30,
        "detector needs cameras the episode lacks",
        "episode refused before any query: one line naming the cameras needed and those the "
        "episode has; no re-run suggested, no incomplete sidecar",
    )


# ---------------------------------------------------------------- row 31: FIFOs


@pytest.mark.parametrize("name", [CONFIG, WEIGHTS])
def test_row31_fifo_in_a_detector_folder_is_refused_not_waited_on(
    tmp_path: Path, name: str, record_figure
) -> None:
    ep = make_eps(tmp_path / "eps", 1)[0]
    det = make_detector(tmp_path / "det")
    (det / name).unlink()
    os.mkfifo(det / name)
    code = (
        "import sys; from labeler.cli import main; "
        f"sys.exit(main({[str(a) for a in label(ep, det)]!r}))"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # A generous ceiling: a blocked reader fails the test instead of hanging the suite.
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env
    )
    line = one_line(r.stderr)
    assert r.returncode == 2, r.stderr
    assert str(det / name) in line and "FIFO" in line, line
    record_figure(
        31,
        f"a FIFO named {name} in the --model folder",
        "refused at once (exit 2, one line naming the FIFO), never opened for a blocking read",
    )


# ---------------------------------------------------------------- row 32: eval and export


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "-inf"])
def test_row32_eval_refuses_a_non_finite_or_negative_detector_latency(
    tmp_path: Path, value: str, capsys, record_figure
) -> None:
    from trainer.eval_cli import main as eval_main

    run = tmp_path / "run"
    run.mkdir()
    assert eval_main([str(run), f"--detector-latency={value}"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "--detector-latency" in line and value.lstrip("-") in line, line
    record_figure(
        32, f"bpp-eval --detector-latency {value}", "refused at parse time: exit 2, one line"
    )


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One tiny recorded variable_password demo, stub-labeled, and a 1-step `current` run."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim.record import record_episode
    from tests.trainer.factory import TINY
    from trainer.cli import main as train

    root = tmp_path_factory.mktemp("round3_eval")
    assert record_episode("variable_password", 0, root / "eps", image_size=48).path
    assert label_main([str(root / "eps"), "--task", "variable_password", "-q"]) == 0
    run = root / "run"
    args = [str(root / "eps"), "--task", "variable_password", "--method", "current"]
    assert train([*args, "--out", str(run), *TINY, "--steps", "1"]) == 0
    return run


def test_row32_eval_out_under_a_file_is_refused_before_any_rollout(
    sim_run: Path, tmp_path: Path, capsys, record_figure
) -> None:
    from trainer.eval_cli import main as eval_main

    a_file = tmp_path / "somefile"
    a_file.write_text("x")
    capsys.readouterr()
    argv = [str(sim_run), "--episodes", "1", "--max-steps", "5", "--out", str(a_file / "x")]
    assert eval_main(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert str(a_file) in line and "not a folder" in line and "--out" in line, line
    assert a_file.read_text() == "x" and not (sim_run / "eval.json").exists()
    folder = tmp_path / "a_folder"
    folder.mkdir()
    assert eval_main([*argv[:-1], str(folder)]) == 2  # --out naming a folder
    assert "is a folder" in one_line(capsys.readouterr().err)
    record_figure(
        32,
        "bpp-eval --out under a file (or naming a folder)",
        "refused before any rollout: exit 2, one line naming the path; nothing written",
    )


def test_row32_mcap_export_on_a_full_disk_is_one_line_and_leaves_nothing(
    tmp_path: Path, capsys, record_figure
) -> None:
    # ~280 KiB of frames: more than the 128 KiB destination file system holds.
    src = write_episode(
        tmp_path / "eps" / "ep.mcap", "mcap", EpisodeSpec(duration_s=3.0, size=96, seed=3)
    )
    assert src.stat().st_size > 256 * 1024
    write_keyframes(src, TASK, (NS,))
    with tmpfs(128) as small:
        dest = small / "exports" / "day1"
        rc = label_main(["export", str(src), "--task", TASK, "--to", "mcap", "--dest", str(dest)])
        line = one_line(capsys.readouterr().err)
        assert rc == 1, line
        assert str(dest / "ep.mcap") in line and "disk is full" in line, line
        left = [p.name for p in small.rglob("*")]
        assert left == [], left  # no part file, no folder the export made
    record_figure(
        32,
        "disk full during bpp-label export --to mcap",
        "exit 1, one line (the file, 'the disk is full', the fix); no temp file or new "
        "folder left behind",
    )


def test_row32_mcap_export_into_its_source_folder_is_refused(
    tmp_path: Path, capsys, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 2, dataclasses.replace(SPEC, duration_s=2.0))
    for ep in eps:
        write_keyframes(ep, TASK, (NS,))
    dest = tmp_path / "eps" / "exported"
    argv = ["export", str(tmp_path / "eps"), "--task", TASK, "--to", "mcap", "--dest", str(dest)]
    assert label_main(argv) == 1
    line = one_line(capsys.readouterr().err)
    assert str(dest) in line and "inside the source folder" in line and "--dest" in line, line
    assert not dest.exists()
    # The same export beside the source folder is written.
    assert label_main([*argv[:-1], str(tmp_path / "exported")]) == 0
    assert sorted(p.name for p in (tmp_path / "exported").glob("*.mcap")) == [
        "ep00.mcap",
        "ep01.mcap",
    ]
    record_figure(
        32,
        "bpp-label export --to mcap with --dest inside the source folder",
        "refused as the LeRobot export is: one line, exit 1, nothing written inside the source",
    )
