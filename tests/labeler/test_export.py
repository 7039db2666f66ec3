"""`bpp-label export`: LeRobot copies with a keyframe column, MCAP copies with a keyframe
channel and a `foxglove.Event` channel; checked with independent readers (pyarrow; mcap +
mcap_ros2; the foxglove-sdk's own Event type; PyAV decoding the exported video packets)."""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from data_schemas.readers import open_episode
from labeler.cli import main as label_main
from tests.episode_factory import EpisodeSpec, Format, write_episode
from tests.formats_factory import (
    AlohaSpec,
    LeRobotSpec,
    write_aloha,
    write_keyframes,
    write_lerobot,
)

NS = 1_000_000_000
TASK = "drawer_search"
COL = "bpp_keyframe_drawer_search"


def _files(root: Path) -> dict[str, tuple[bytes, int]]:
    return {
        str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_lerobot_copy_gets_a_keyframe_column(
    tmp_path: Path, version: str, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_lerobot(tmp_path / "src" / "ds", LeRobotSpec(version=version))
    out = tmp_path / "sidecars"
    # Episode 0: keyframes at 1.0 s and 2.05 s (between rows: the row at or before, 20);
    # episode 1 has no sidecar: exported unmarked, reported.
    write_keyframes(root / "episode_000000", TASK, (NS, 2_050_000_000), out, root)
    before = _files(root)
    dest = tmp_path / "export"
    rc = label_main(
        [
            "export",
            str(root),
            "--task",
            TASK,
            "--to",
            "lerobot",
            "--dest",
            str(dest),
            "--out",
            str(out),
        ]
    )
    assert rc == 1  # episode 1 had no sidecar
    assert "episode_000001: no sidecar" in capsys.readouterr().err
    assert _files(root) == before  # the source dataset is untouched
    copy = dest / "ds"
    info = json.loads((copy / "meta/info.json").read_text())
    assert info["features"][COL] == {"dtype": "bool", "shape": [1], "names": None}
    rows = pq.read_table(sorted((copy / "data").rglob("*.parquet"))).to_pylist()
    assert len(rows) == 60
    marked = sorted((r["episode_index"], r["frame_index"]) for r in rows if r[COL])
    assert marked == [(0, 10), (0, 20)]
    events = pq.read_table(copy / "meta/bpp_keyframes_drawer_search.parquet").to_pylist()
    assert [(e["episode_index"], e["frame_index"], e["t_ns"]) for e in events] == [
        (0, 10, NS),
        (0, 20, 2_050_000_000),
    ]
    # The copy is still a dataset we (and so LeRobot's layout rules) read: same frames.
    with open_episode(copy / "episode_000001") as ep, open_episode(root / "episode_000001") as src:
        t = int(ep.step_times()[7])
        assert (ep.frames("/cam_high", [t])[t].rgb() == src.frames("/cam_high", [t])[t].rgb()).all()
    assert (
        label_main(
            [
                "export",
                str(root),
                "--task",
                TASK,
                "--to",
                "lerobot",
                "--dest",
                str(dest),
                "--out",
                str(out),
            ]
        )
        == 1
    )
    assert "already exists" in capsys.readouterr().err


def test_lerobot_copy_carries_no_sidecars_backups_or_lock_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_lerobot(tmp_path / "src" / "ds", LeRobotSpec(version="v3.0"))
    for ep in ("episode_000000", "episode_000001"):  # beside the episodes, inside the dataset
        write_keyframes(root / ep, TASK, (NS,))
    side = root / f"episode_000000.{TASK}.keyframes.json"
    (root / f"{side.name}.rev0.bak").write_bytes(side.read_bytes())  # a forced relabel's
    (root / ".bpp-leases.lock").write_bytes(b"")  # the viewer's
    own = {p.name for p in root.iterdir()}
    assert side.name in own and ".bpp-sidecars.lock" in own  # what the source holds
    dest = tmp_path / "export"
    argv = ["export", str(root), "--task", TASK, "--to", "lerobot", "--dest", str(dest)]
    assert label_main(argv) == 0, capsys.readouterr().err
    copied = [p.relative_to(dest / "ds") for p in (dest / "ds").rglob("*")]
    assert copied and not [
        p for p in copied if ".keyframes.json" in p.name or p.name.startswith(".bpp-")
    ]
    source = {p.relative_to(root) for p in root.rglob("*")}
    dropped = {p.name for p in source - set(copied)}
    assert dropped == {
        f"episode_000000.{TASK}.keyframes.json",
        f"episode_000001.{TASK}.keyframes.json",
        f"episode_000000.{TASK}.keyframes.json.rev0.bak",
        ".bpp-sidecars.lock",
        ".bpp-leases.lock",
    }


class JsonDecoderFactory(McapDecoderFactory):
    """JSON channels (Foxglove's well-known types with a jsonschema schema)."""

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        return json.loads if message_encoding == "json" else None


EVENTS = "/bpp/keyframes/events"


def _decoded(
    path: Path, events: list[tuple[int, str, dict[str, Any]]] | None = None
) -> tuple[Counter[str], list[tuple[int, dict[str, object]]], dict[str, dict[str, str]]]:
    counts: Counter[str] = Counter()
    kfs = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            if channel.topic == "/bpp/keyframes":
                kfs.append((message.log_time, json.loads(msg.data)))
            if channel.topic == EVENTS and events is not None:
                assert schema is not None
                events.append((message.log_time, schema.name, msg))
        f.seek(0)
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return counts, kfs, meta


def test_mcap_copy_gets_a_keyframe_channel_and_metadata(tmp_path: Path) -> None:
    src = write_episode(tmp_path / "eps" / "ep_3.mcap", "mcap", EpisodeSpec(duration_s=3.0))
    write_keyframes(src, TASK, (NS, 2 * NS))
    src_counts, _, src_meta = _decoded(src)
    dest = tmp_path / "out"
    assert (
        label_main(
            ["export", str(tmp_path / "eps"), "--task", TASK, "--to", "mcap", "--dest", str(dest)]
        )
        == 0
    )
    events: list[tuple[int, str, dict[str, Any]]] = []
    counts, kfs, meta = _decoded(dest / "ep_3.mcap", events)
    assert counts == src_counts + Counter({"/bpp/keyframes": 2, EVENTS: 2})
    assert [(t, name) for t, name, _ in events] == [
        (NS, "foxglove.Event"),
        (2 * NS, "foxglove.Event"),
    ]
    # The message is the foxglove-sdk's Event: start = end = the keyframe time, metadata.
    fox = pytest.importorskip("foxglove.messages")
    for t, _, ev in events:
        assert ev["start_time"] == ev["end_time"] == {"sec": t // NS, "nsec": t % NS}
        md = {kv["key"]: kv["value"] for kv in ev["metadata"]}
        assert md["task"] == TASK and md["source"] == "vlm"
        assert md["review_status"] == "unreviewed" and md["revision"] == "0"
        sdk = fox.Event(
            start_time=fox.Timestamp(**ev["start_time"]),
            end_time=fox.Timestamp(**ev["end_time"]),
            metadata=[fox.KeyValuePair(**kv) for kv in ev["metadata"]],
        )
        assert sdk.encode()  # every field name is one the SDK's schema has
    assert [(t, k["t_ns"], k["task"]) for t, k in kfs] == [(NS, NS, TASK), (2 * NS, 2 * NS, TASK)]
    assert meta["bpp.keyframes"]["n_keyframes"] == "2"
    assert json.loads(meta["bpp.keyframes"]["keyframes_t_ns"]) == [NS, 2 * NS]
    assert meta["bpp.episode"] == src_meta["bpp.episode"]
    with open_episode(dest / "ep_3.mcap") as ep:
        assert "/bpp/keyframes" in ep.topics and ep.has_ground_truth()


@pytest.mark.parametrize("fmt", ["bag1", "bag2_sqlite"])
def test_bags_convert_to_mcap(tmp_path: Path, fmt: Format) -> None:
    name = "ep.bag" if fmt == "bag1" else "ep"
    src = write_episode(tmp_path / "eps" / name, fmt, EpisodeSpec(duration_s=2.0))
    write_keyframes(src, TASK, (NS,))
    dest = tmp_path / "out"
    args = ["export", str(tmp_path / "eps"), "--task", TASK, "--to", "mcap", "--dest", str(dest)]
    assert label_main(args) == 0
    counts, kfs, _ = _decoded(dest / "ep.mcap")
    with open_episode(src) as a, open_episode(dest / "ep.mcap") as b:
        assert counts == Counter({t: i.count for t, i in a.topics.items()}) + Counter(
            {"/bpp/keyframes": 1, EVENTS: 1}
        )
        cam = a.image_topics()[0]
        t = int(a.topics[cam].times_ns[5])
        assert b.frames(cam, [t])[t].data == a.frames(cam, [t])[t].data
    assert [t for t, _ in kfs] == [NS]


def test_aloha_episode_exports_as_mcap(tmp_path: Path) -> None:
    src = write_aloha(tmp_path / "aloha" / "episode_0.hdf5", AlohaSpec(steps=60, compress=True))
    write_keyframes(src, TASK, (NS // 2,))
    dest = tmp_path / "out"
    assert (
        label_main(["export", str(src), "--task", TASK, "--to", "mcap", "--dest", str(dest)]) == 0
    )
    counts, kfs, meta = _decoded(dest / "episode_0.mcap")
    assert counts == Counter(
        {
            "/cam_high": 60,
            "/cam_left_wrist": 60,
            "/joint_states": 60,
            "/action": 60,
            "/bpp/keyframes": 1,
            EVENTS: 1,
        }
    )
    assert kfs[0][0] == NS // 2 and meta["aloha.episode"]["compress"] == "true"
    with open_episode(dest / "episode_0.mcap") as ep, open_episode(src) as a:
        t = int(a.step_times()[9])
        assert ep.frames("/cam_high", [t])[t].data == a.frames("/cam_high", [t])[t].data


def test_missing_or_stale_sidecar_is_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = write_aloha(tmp_path / "a" / "e.hdf5", AlohaSpec(steps=10))
    dest = tmp_path / "out"
    assert (
        label_main(["export", str(src), "--task", TASK, "--to", "mcap", "--dest", str(dest)]) == 1
    )
    assert "no sidecar" in capsys.readouterr().err
    write_keyframes(src, TASK, (0,))
    os.utime(src)
    import h5py

    with h5py.File(src, "a") as f:
        f["action"][0, 0] = 7.0
    assert (
        label_main(["export", str(src), "--task", TASK, "--to", "mcap", "--dest", str(dest)]) == 1
    )
    assert "labels another version" in capsys.readouterr().err
    assert not dest.exists() or not list(dest.rglob("*.mcap"))
    assert (
        label_main(["export", str(src), "--task", TASK, "--to", "lerobot", "--dest", str(dest)])
        == 1
    )
    # ALOHA becomes a new LeRobot dataset; the stale sidecar is reported, nothing marked.
    assert "labels another version" in capsys.readouterr().err
    assert (dest / "a" / "meta" / "info.json").is_file()
    assert (
        label_main(["export", str(src), "--task", "nope", "--to", "mcap", "--dest", str(dest)]) == 2
    )


def test_editing_the_lerobot_copy_leaves_the_source_byte_identical(tmp_path: Path) -> None:
    root = write_lerobot(tmp_path / "src" / "ds", LeRobotSpec(version="v3.0"))
    stats = {
        "observation.state": {
            "min": [0.0],
            "max": [1.0],
            "mean": [0.5],
            "std": [0.1],
            "count": [60],
            "q01": [0.0],
            "q99": [1.0],
        },
    }
    (root / "meta/stats.json").write_text(json.dumps(stats))
    out = tmp_path / "sidecars"
    write_keyframes(root / "episode_000000", TASK, (NS, 2 * NS), out, root)
    write_keyframes(root / "episode_000001", TASK, (NS,), out, root)
    before = {k: v[0] for k, v in _files(root).items()}
    dest = tmp_path / "export"
    args = ["export", str(root), "--task", TASK, "--to", "lerobot", "--dest", str(dest)]
    assert label_main([*args, "--out", str(out)]) == 0
    copy = dest / "ds"
    for p in copy.rglob("*"):  # every file of the copy is its own inode
        if p.is_file():
            src = root / p.relative_to(copy)
            assert not src.exists() or not os.path.samefile(p, src)
            assert p.stat().st_nlink == 1
    # Edit the copy in place (as a user's script would: open for update, write over bytes).
    for p in sorted(copy.rglob("*.mp4")) + sorted((copy / "data").rglob("*.parquet")):
        with open(p, "r+b") as f:
            f.seek(100)
            f.write(b"edited!")
    assert {k: v[0] for k, v in _files(root).items()} == before
    # stats.json: the new column next to the old entries, with the same statistics.
    new = json.loads((copy / "meta/stats.json").read_text())
    assert new["observation.state"] == stats["observation.state"]
    assert set(new[COL]) == {"min", "max", "mean", "std", "count", "q01", "q99"}
    assert new[COL]["count"] == [60] and new[COL]["max"] == [1.0] and new[COL]["min"] == [0.0]
    assert new[COL]["mean"] == pytest.approx([3 / 60])
    assert new[COL]["q01"] == [0.0] and new[COL]["q99"] == [1.0]  # 3 of 60 rows: top 5%


@pytest.mark.parametrize(("codec", "fmt"), [("libsvtav1", "av1"), ("libx264", "h264")])
def test_lerobot_video_exports_as_compressed_video_packets(
    tmp_path: Path, codec: str, fmt: str
) -> None:
    import av

    spec = LeRobotSpec(
        version="v3.0", episodes=1, codec=codec, size=(96, 128), textured=True, duration_s=3.0
    )
    root = write_lerobot(tmp_path / "ds", spec)
    write_keyframes(root / "episode_000000", TASK, (NS,))
    dest = tmp_path / "out"
    args = ["export", str(root / "episode_000000"), "--task", TASK, "--to", "mcap"]
    assert label_main([*args, "--dest", str(dest)]) == 0
    mcap_path = dest / "episode_000000.mcap"
    source_bytes = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    assert mcap_path.stat().st_size <= 3 * source_bytes
    frames: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            if schema is not None and schema.name == "foxglove.CompressedVideo":
                frames.setdefault(channel.topic, []).append((message.log_time, msg))
    assert sorted(frames) == ["/cam_high", "/cam_left_wrist"]
    with open_episode(root / "episode_000000") as ep:
        rows = [int(t) for t in ep.step_times()]
        first = ep.frames("/cam_high", [rows[0]])[rows[0]].rgb()
    cam = frames["/cam_high"]
    assert [t for t, _ in cam] == rows  # one packet per row, logged at the row's time
    assert {m["format"] for _, m in cam} == {fmt}
    assert cam[0][1]["timestamp"] == {"sec": 0, "nsec": 0}
    # The packets alone (no MP4 around them) decode: a fresh decoder, message by message.
    import base64

    dec: Any = av.CodecContext.create(fmt if fmt != "av1" else "libdav1d", "r")
    decoded = []
    for _, m in cam:
        decoded.extend(dec.decode(av.Packet(base64.b64decode(m["data"]))))
    decoded.extend(dec.decode(None))
    assert len(decoded) == len(rows)
    assert (decoded[0].to_ndarray(format="rgb24") == first).all()


def _language_events_type() -> Any:
    """LeRobot's `language_events` Arrow type (lerobot.datasets.language, as of v3.0)."""
    import pyarrow as pa

    json_t = pa.json_() if hasattr(pa, "json_") else pa.string()
    return pa.list_(
        pa.struct(
            [
                pa.field("role", pa.string(), nullable=False),
                pa.field("content", pa.string()),
                pa.field("style", pa.string()),
                pa.field("camera", pa.string()),
                pa.field("tool_calls", pa.list_(json_t)),
            ]
        )
    )


def test_keyframes_land_in_lerobots_language_events_column_when_declared(tmp_path: Path) -> None:
    import pyarrow as pa

    root = write_lerobot(tmp_path / "src" / "ds", LeRobotSpec(version="v3.0"))
    # Annotate the dataset as lerobot-annotate does: the column on every row, one user
    # interjection on episode 0 frame 3, the feature declared with dtype "language".
    (data,) = sorted((root / "data").rglob("*.parquet"))
    table = pq.read_table(data)
    speech = {"role": "user", "content": "wait", "style": "interjection", "camera": None,
              "tool_calls": None}  # fmt: skip
    cells = [
        [speech] if (e, i) == (0, 3) else []
        for e, i in zip(
            table.column("episode_index").to_pylist(),
            table.column("frame_index").to_pylist(),
            strict=True,
        )
    ]
    storage = pa.list_(
        pa.struct([f if f.name != "tool_calls" else f.with_type(pa.list_(pa.string()))
                   for f in _language_events_type().value_type])
    )  # fmt: skip
    events = pa.array(cells, storage).cast(_language_events_type())
    table = table.append_column("language_events", events)
    pq.write_table(table, data)
    info = json.loads((root / "meta/info.json").read_text())
    info["features"]["language_events"] = {"dtype": "language", "shape": [1], "names": None}
    (root / "meta/info.json").write_text(json.dumps(info))
    out = tmp_path / "sidecars"
    write_keyframes(root / "episode_000000", TASK, (300_000_000, NS), out, root)
    dest = tmp_path / "export"
    args = ["export", str(root), "--task", TASK, "--to", "lerobot", "--dest", str(dest)]
    assert label_main([*args, "--out", str(out)]) == 1  # episode 1 has no sidecar
    (copy,) = sorted((dest / "ds" / "data").rglob("*.parquet"))
    got = pq.read_table(copy)
    assert got.schema.field("language_events").type == _language_events_type()
    by_frame = {
        (r["episode_index"], r["frame_index"]): r["language_events"] for r in got.to_pylist()
    }
    ours = {k: v for k, v in by_frame.items() if v}
    assert sorted(ours) == [(0, 3), (0, 10)]
    assert ours[(0, 3)][0] == speech  # the interjection kept, the keyframe after it
    for rows in (ours[(0, 3)][1:], ours[(0, 10)]):
        (row,) = rows
        assert row["style"] == "bpp_keyframe" and row["role"] == "assistant"
        assert row["content"] == f"keyframe: {TASK} (vlm, unreviewed)"
        assert row["camera"] is None
    # Exporting that copy again replaces our rows instead of doubling them.
    again = tmp_path / "again"
    write_keyframes(dest / "ds" / "episode_000000", TASK, (NS,), out / "copy", dest / "ds")
    args2 = ["export", str(dest / "ds"), "--task", TASK, "--to", "lerobot", "--dest", str(again)]
    assert label_main([*args2, "--out", str(out / "copy")]) == 1
    rows2 = pq.read_table(sorted((again / "ds" / "data").rglob("*.parquet"))[0]).to_pylist()
    ours2 = {(r["episode_index"], r["frame_index"]): r["language_events"] for r in rows2}
    assert ours2[(0, 3)] == [speech] and len(ours2[(0, 10)]) == 1


def test_lerobot_export_on_a_full_disk_is_one_line_and_leaves_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tests.reliability.helpers import fill, tmpfs

    root = write_lerobot(tmp_path / "src" / "ds", LeRobotSpec())
    write_keyframes(root / "episode_000000", TASK, (NS,), tmp_path / "sc", root)
    with tmpfs(1024) as small:
        fill(small)
        dest = small / "exports"
        args = ["export", str(root), "--task", TASK, "--to", "lerobot", "--dest", str(dest)]
        rc = label_main([*args, "--out", str(tmp_path / "sc")])
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if "episode_000001" not in ln]
        assert rc == 1 and len(lines) == 1, err
        assert str(dest / "ds") in lines[0] and "disk is full" in lines[0], err
        assert sorted(p.name for p in small.iterdir()) == ["filler"]


def test_one_failed_export_is_one_reported_line_and_the_caller_goes_on() -> None:
    import errno

    from data_schemas.errors import BppError
    from labeler.export_cli import _exporting

    lines: list[str] = []

    def unreadable() -> int:
        raise OSError(errno.EACCES, "Permission denied")

    def ours() -> int:
        raise BppError("ep.mcap: no sidecar; run bpp-label first")

    assert _exporting(Path("ep.mcap"), lines.append, lambda: 3) == 3
    assert _exporting(Path("ep.mcap"), lines.append, unreadable) is None
    assert _exporting(Path("ep.mcap"), lines.append, ours) is None
    assert lines == [
        "ep.mcap: Permission denied; not exported",
        "ep.mcap: no sidecar; run bpp-label first",
    ]
