"""bpp-train's start-of-run summary (trainer/data/summary.py): the text from plain data, and what
a real tiny run prints on stdout when stdout is not a terminal."""

from __future__ import annotations

from tests.trainer.factory import TINY, make_dataset_dir
from trainer.cli import main
from trainer.data.summary import StartSummary, Stream, summary_text


def _summary(**kw: object) -> StartSummary:
    base: dict[str, object] = dict(
        found=6,
        train=4,
        heldout=("ep_2.mcap",),
        skipped=1,
        first_skip="ep_5.bag: no /action topic",
        cameras=("/cam_top", "/cam_wrist"),
        camera_rate_hz=15.0,
        action=Stream("topic /joint_commands", 4, 50.0),
        proprio=Stream("topic /joint_states", 4, 50.0),
        keyframes=(0, 2, 3, 1),
        delta_s=3.0,
        image_size=32,
        cache_frames=450,
        cache_bytes=1_382_400,
        cache_built=8,
        cache_dir="/data/.bpp_frame_cache",
    )
    return StartSummary(**(base | kw))  # type: ignore[arg-type]


def test_summary_text_says_what_was_found_and_picked() -> None:
    assert summary_text(_summary()).splitlines() == [
        "bpp-train: 5 of 6 episodes (4 train, 1 held out: ep_2.mcap); 1 skipped, first: "
        "ep_5.bag: no /action topic",
        "  cameras: /cam_top, /cam_wrist (15 Hz)",
        "  actions: topic /joint_commands, 4-D at 50 Hz",
        "  proprio: topic /joint_states, 4-D at 50 Hz",
        "  keyframes per episode: 0 to 3 (mean 1.5), none in 1; latency Delta 3 s",
        "  frame cache: 450 frames, 1.4 MB at 32 px (8 entries decoded now) in "
        "/data/.bpp_frame_cache",
    ]


def test_methods_without_keyframes_and_runs_without_skips_say_less() -> None:
    text = summary_text(_summary(keyframes=None, delta_s=None, skipped=0, heldout=()))
    assert text.splitlines()[0] == "bpp-train: 4 of 6 episodes (4 train, none held out)"
    assert "keyframes" not in text and "skipped" not in text


def test_a_bpp_run_prints_the_summary_on_stdout(tmp_path, capsys) -> None:
    data = make_dataset_dir(tmp_path, n=3)
    (data / "broken.mcap").write_bytes(b"not an mcap file")
    args = [str(data), "--task", "fixed_password", "--method", "bpp", "--out", str(tmp_path / "r")]
    assert main([*args, *TINY, "--steps", "2", "--chunk", "4", "--val-fraction", "0.34"]) == 0
    out = capsys.readouterr().out
    first = next(line for line in out.splitlines() if " of 4 episodes " in line)
    assert first.startswith("bpp-train: 3 of 4 episodes (2 train, 1 held out: ep_0.mcap); ")
    assert "1 skipped, first: " in first and "broken.mcap: not an MCAP file" in first
    assert "  keyframes per episode: 1 to 3 (mean 2.0); latency Delta 0.5 s" in out
    assert "  actions: topic /action, 3-D at 50 Hz" in out
    assert "  cameras: /cam_top/image/compressed, /cam_wrist/image/compressed (15 Hz)" in out
    assert "  frame cache: 270 frames, 829.4 kB at 32 px (6 entries decoded now) in " in out
