"""Sidecars under --out: one path per episode, mirrored relative to the
parent of the root it was found under; the summary, the viewer and the trainer's lookup
agree on it."""

from __future__ import annotations

from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from data_schemas.placement import display_name, mirrored
from labeler.cli import main as label_main
from tests.formats_factory import AlohaSpec, LeRobotSpec, write_aloha, write_lerobot
from tests.support.vlm_servers import FakeOpenAIServer
from viewer.catalog import Catalog

TASK = "drawer_search"
ARGS = ["--task", TASK, "--vlm", "openai", "--model", "fake-vl", "--no-cache"]


def _label(paths: list[Path], out: Path) -> int:
    with FakeOpenAIServer(answer=lambda req: "NO") as srv:
        return label_main([*map(str, paths), *ARGS, "--base-url", srv.url, "--out", str(out)])


def test_same_named_episodes_in_two_roots_get_two_sidecars(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    day1, day2, out = tmp_path / "day1", tmp_path / "day2", tmp_path / "labels"
    for e, day in enumerate((day1, day2)):
        write_aloha(day / "episode_0.hdf5", AlohaSpec(steps=100, episode=e))
    assert _label([day1, day2], out) == 0
    text = capsys.readouterr().out
    assert "0 conflicts" in text and "episodes: 2 labeled" in text
    assert "day1/episode_0.hdf5" in text and "day2/episode_0.hdf5" in text
    s1 = sc.load(out / "day1" / f"episode_0.hdf5.{TASK}.keyframes.json")
    s2 = sc.load(out / "day2" / f"episode_0.hdf5.{TASK}.keyframes.json")
    assert s1.episode.sha256 != s2.episode.sha256
    # The viewer reads the same files; so does the trainer's lookup (root = the PATH given).
    cat = Catalog([day1, day2], TASK, out)
    assert sorted(e.sidecar for e in cat.entries) == sorted(
        [
            out / "day1" / f"episode_0.hdf5.{TASK}.keyframes.json",
            out / "day2" / f"episode_0.hdf5.{TASK}.keyframes.json",
        ]
    )
    assert all(cat.state(e).status == "unreviewed" for e in cat.entries)
    for day in (day1, day2):
        assert sc.sidecar_path(day / "episode_0.hdf5", TASK, out, day).is_file()


def test_two_lerobot_datasets_land_under_their_names(tmp_path: Path) -> None:
    a = write_lerobot(tmp_path / "ds_a", LeRobotSpec(episodes=1, duration_s=2.0))
    b = write_lerobot(tmp_path / "ds_b", LeRobotSpec(episodes=1, duration_s=2.0))
    out = tmp_path / "labels"
    assert _label([a, b], out) == 0
    for ds in ("ds_a", "ds_b"):
        assert (out / ds / f"episode_000000.{TASK}.keyframes.json").is_file()


def test_an_episode_named_directly_lands_where_its_folder_would(tmp_path: Path) -> None:
    ep = write_aloha(tmp_path / "day1" / "episode_3.hdf5", AlohaSpec(steps=60))
    out = tmp_path / "labels"
    assert _label([ep], out) == 0
    assert (out / "day1" / f"episode_3.hdf5.{TASK}.keyframes.json").is_file()
    assert mirrored(ep, ep.parent) == mirrored(ep, tmp_path / "day1") == Path("day1/episode_3.hdf5")
    bag = tmp_path / "day1" / "bag_7"
    assert mirrored(bag, bag) == Path("day1/bag_7")  # a bag folder given as the PATH
    assert (
        display_name(tmp_path / "data" / "sub" / "e.mcap", tmp_path / "data") == "data/sub/e.mcap"
    )


def test_same_named_roots_in_different_places_are_refused_by_name(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    one, two, out = tmp_path / "a" / "day1", tmp_path / "b" / "day1", tmp_path / "labels"
    write_aloha(one / "episode_0.hdf5", AlohaSpec(steps=60, episode=0))
    write_aloha(two / "episode_0.hdf5", AlohaSpec(steps=60, episode=1))
    assert _label([one, two], out) == 1
    err = capsys.readouterr().err
    assert f"{two / 'episode_0.hdf5'}: its sidecar" in err and str(one / "episode_0.hdf5") in err
    assert "different --out" in err
    # The first was labeled; the second was not written over it.
    first = sc.load(out / "day1" / f"episode_0.hdf5.{TASK}.keyframes.json")
    assert first.episode.path.endswith("episode_0.hdf5")
