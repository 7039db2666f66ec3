"""Discovery: a folder that is not a dataset is one line and the search goes on; the same
episode is listed once; entry points are read once however many files there are."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from data_schemas.errors import EpisodeError
from data_schemas.readers import _plugins, discover, discover_items
from labeler.cli import main as label_main
from tests.episode_factory import EpisodeSpec, write_episode
from tests.formats_factory import LeRobotSpec, write_lerobot
from viewer.catalog import Catalog

TASK = "drawer_search"


@pytest.fixture
def mixed(tmp_path: Path) -> Path:
    """A folder with a valid MCAP, a LeRobot dataset, and three folders whose
    meta/info.json is not a LeRobot one (empty, another tool's, unsupported version)."""
    root = tmp_path / "data"
    write_episode(root / "ep_a.mcap", "mcap", EpisodeSpec(duration_s=2.0))
    write_lerobot(root / "ds", LeRobotSpec(episodes=1, duration_s=2.0))
    for name, info in {
        "empty": "",
        "other_tool": json.dumps({"name": "calibration", "version": 3}),
        "old_lerobot": json.dumps({"codebase_version": "v1.6", "features": {}}),
    }.items():
        (root / name / "meta").mkdir(parents=True)
        (root / name / "meta" / "info.json").write_text(info)
    # An episode beside a foreign meta/info.json is still found.
    write_episode(root / "other_tool" / "ep_b.mcap", "mcap", EpisodeSpec(duration_s=2.0))
    return root


def test_a_folder_that_is_not_a_dataset_is_one_line_and_discovery_goes_on(mixed: Path) -> None:
    found = discover_items([mixed])
    assert [ep.relative_to(mixed).as_posix() for ep in found.paths] == [
        "ds/episode_000000",
        "ep_a.mcap",
        "other_tool/ep_b.mcap",
    ]
    assert len(found.problems) == 3
    for name in ("empty", "other_tool", "old_lerobot"):
        (line,) = [p for p in found.problems if f"{mixed / name / 'meta' / 'info.json'}" in p]
        assert "\n" not in line
    assert any("v1.6" in p and "convert" in p for p in found.problems)
    assert all(root == mixed for _, root in found.episodes)


def test_nested_problems_go_to_the_callback_and_a_missing_path_still_raises(mixed: Path) -> None:
    seen: list[str] = []
    assert len(discover([mixed], on_problem=seen.append)) == 3
    assert len(seen) == 3
    with pytest.raises(EpisodeError, match="no such file"):
        discover([mixed / "nope"])
    found = discover_items([mixed / "nope", mixed / "ep_a.mcap"])
    assert found.paths == [mixed / "ep_a.mcap"] and "no such file" in found.problems[0]


def test_bpp_label_and_bpp_view_label_the_valid_episodes_beside_a_bad_info_json(
    mixed: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = label_main([str(mixed), "--task", TASK, "-q"])
    err = capsys.readouterr().err
    assert rc == 1  # the three folders are reported
    assert "no episodes found" not in err
    assert err.count("meta/info.json") >= 3
    assert (mixed / f"ep_a.mcap.{TASK}.keyframes.json").is_file()
    assert (mixed / "other_tool" / f"ep_b.mcap.{TASK}.keyframes.json").is_file()
    cat = Catalog([mixed], TASK)
    assert {e.key for e in cat.entries} == {
        "ds/episode_000000",
        "ep_a.mcap",
        "other_tool/ep_b.mcap",
    }
    assert len(cat.skipped) == 3
    dest = mixed.parent / "exported"
    rc = label_main(["export", str(mixed), "--task", TASK, "--to", "mcap", "--dest", str(dest)])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("meta/info.json") >= 3  # the three folders, one line each
    assert (dest / "ep_a.mcap").is_file() and (dest / "other_tool" / "ep_b.mcap").is_file()


def test_an_episode_named_twice_is_listed_once(mixed: Path) -> None:
    found = discover_items([mixed / "ep_a.mcap", mixed, mixed / "ep_a.mcap"])
    assert [ep.name for ep in found.paths].count("ep_a.mcap") == 1
    assert found.episodes[0] == (mixed / "ep_a.mcap", mixed)


def test_entry_points_are_read_once_for_a_big_folder(tmp_path: Path) -> None:
    for i in range(2000):
        (tmp_path / f"notes_{i:04d}.txt").write_text("x")
    write_episode(tmp_path / "ep.mcap", "mcap", EpisodeSpec(duration_s=1.0))
    _plugins.cache_clear()
    assert discover([tmp_path]) == [tmp_path / "ep.mcap"]
    info = _plugins.cache_info()
    assert info.misses == 1  # not once per file


POINTER = (
    "version https://git-lfs.github.com/spec/v1\n"
    "oid sha256:4d7a214614ab2935c943f9e0ff69d22eadbb8f32b1258daaa5e2ca24d17e2393\nsize 9000\n"
)


def test_a_lerobot_clone_without_lfs_data_says_git_lfs_pull(tmp_path: Path) -> None:
    from data_schemas.readers import open_episode

    v3 = write_lerobot(tmp_path / "v3", LeRobotSpec(version="v3.0", episodes=1, duration_s=1.0))
    for f in (v3 / "meta" / "episodes").rglob("*.parquet"):
        f.write_text(POINTER)  # what `git clone` leaves without git-lfs
    v2 = write_lerobot(tmp_path / "v2", LeRobotSpec(version="v2.1", episodes=1, duration_s=1.0))
    for f in (v2 / "videos").rglob("*.mp4"):
        f.write_text(POINTER)
    found = discover_items([tmp_path])
    assert found.paths == [v2 / "episode_000000"]
    (line,) = found.problems
    assert "git lfs pull" in line and str(v3 / "meta" / "episodes") in line
    with open_episode(v2 / "episode_000000") as ep:
        cam = ep.image_topics()[0]
        with pytest.raises(EpisodeError, match="git lfs pull"):
            ep.frames(cam, [0])
