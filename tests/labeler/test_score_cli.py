"""`bpp-label score` end to end on real episode files and sidecars."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from data_schemas.tasks import get_task
from labeler.cli import main as label_main
from labeler.score_cli import main, parse_spec
from tests.episode_factory import NS

TASK = "drawer_search"  # 1 Hz, signal drawer_open, wrist camera


@pytest.fixture
def labeled(make_episode, tmp_path: Path) -> Path:
    """Two episodes (drawer open 1.5-3.0 s and 4.2-5.5 s; 2.5-4 s) labeled by the stub."""
    d = tmp_path / "eps"
    d.mkdir()
    make_episode("a", "mcap", folder=d, events=((1.5, 3.0), (4.2, 5.5)))
    make_episode("b", "mcap", folder=d, events=((2.5, 4.0),))
    assert label_main([str(d), "--task", TASK, "-q", "--no-cache"]) == 0
    return d


def review(path: Path, keyframes_s: tuple[float, ...], status: str = "edited") -> None:
    side = sc.load(path)
    kfs = tuple(sc.Keyframe(round(t * NS), 0, "human") for t in keyframes_s)
    new = dataclasses.replace(
        side, keyframes=kfs, review=dataclasses.replace(side.review, status=status)
    )
    sc.save(path, new, side.review.revision)


def test_stub_labels_score_perfectly_against_ground_truth(labeled: Path, tmp_path, capsys) -> None:
    out = tmp_path / "score.json"
    assert (
        main([str(labeled), "--task", TASK, "--against", "ground-truth", "--json", str(out)]) == 0
    )
    rep = json.loads(out.read_text())
    (v,) = rep["variants"]
    assert v["overall"]["tp"] == 3 and v["overall"]["fp"] == 0 and v["overall"]["fn"] == 0
    assert v["overall"]["f1"] == 1.0 and v["overall"]["agreement"] == 1.0
    assert len(v["episodes"]) == 2
    table = capsys.readouterr().out
    assert "overall" in table and "a.mcap" in table


def test_reviewed_reference_counts_the_persons_edits(labeled: Path, tmp_path) -> None:
    # stub keyframes: a at 2 s and 5 s, b at 3 s. The person moves a's second one earlier
    # (3.5 s: outside tau of 5 s) and accepts b.
    review(sc.sidecar_path(labeled / "a.mcap", TASK), (2.0, 3.5))
    review(sc.sidecar_path(labeled / "b.mcap", TASK), (3.0,), status="accepted")
    out = tmp_path / "s.json"
    assert main([str(labeled), "--task", TASK, "--tau", "1", "--json", str(out)]) == 0
    o = json.loads(out.read_text())["variants"][0]["overall"]
    assert (o["tp"], o["fp"], o["fn"]) == (2, 1, 1)
    assert o["precision"] == pytest.approx(2 / 3) and o["recall"] == pytest.approx(2 / 3)


def test_unreviewed_episodes_are_skipped(labeled: Path, capsys) -> None:
    assert main([str(labeled), "--task", TASK]) == 1
    assert "not reviewed yet" in capsys.readouterr().err


def test_compare_variants_leaves_the_real_sidecars_alone(labeled: Path, tmp_path, capsys) -> None:
    before = {p: p.read_bytes() for p in labeled.glob("*.keyframes.json")}
    prompt = tmp_path / "v2.toml"
    prompt.write_text(
        '[task]\nname = "drawer_v2"\nprompt = "Is any drawer open?"\nsignal = "drawer_open"\n'
        "use_previous = false\n"
    )
    out = tmp_path / "cmp.json"
    rc = main(
        [
            str(labeled),
            "--task",
            TASK,
            "--against",
            "ground-truth",
            "--no-cache",
            "--json",
            str(out),
            "--compare",
            "stub",
            "--compare",
            str(prompt),
            "--compare",
            "label=noisy,stub_fpr=0.5,stub_fnr=0.5,seed=3",
        ]
    )
    assert rc == 0
    assert {p: p.read_bytes() for p in labeled.glob("*.keyframes.json")} == before
    rep = json.loads(out.read_text())
    labels = [v["label"] for v in rep["variants"]]
    assert labels == ["stub", str(prompt), "noisy"]
    assert rep["variants"][0]["overall"]["f1"] == 1.0
    assert rep["variants"][1]["spec"]["task"] == "drawer_v2"
    assert rep["variants"][1]["overall"]["f1"] == 1.0
    assert rep["variants"][2]["overall"]["agreement"] < 1.0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("variant") and lines[4].startswith("noisy")


def test_parse_spec_forms() -> None:
    task = get_task(TASK)
    v = parse_spec("gemini:gemini-2.5-flash", task, "stub", "", None)
    assert (v.vlm, v.model, v.task) == ("gemini", "gemini-2.5-flash", task)
    v = parse_spec("vlm=openai,model=m,rate=2,label=x", task, "stub", "", None)
    assert (v.vlm, v.model, v.rate_hz, v.label) == ("openai", "m", 2.0, "x")


def test_bad_spec_is_a_usage_error(labeled: Path, capsys) -> None:
    assert main([str(labeled), "--task", TASK, "--compare", "colour=red"]) == 2
    assert "unknown key 'colour'" in capsys.readouterr().err
