"""Closed-loop evaluation: the detector in the loop, intervals, eval.json, bpp-eval end to end."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from data_schemas.tasks import get_task
from tests.trainer.factory import TINY, make_dataset_dir
from trainer.core.config import METHODS
from trainer.evaluation.evaluate import SCHEMA, atomic_write_json, bootstrap_mean, summarize
from trainer.evaluation.intervals import wilson
from trainer.evaluation.online_detectors import DetectorSettings, StubDetector
from trainer.evaluation.rollout import EpisodeResult

NS = 1_000_000_000
VP = get_task("variable_password")


class FakePolicy:
    """Records what a policy is given at each act call; the chunk holds the arm still."""

    def __init__(self, cameras: tuple[str, ...], method: str = "bpp", history: int = 0):
        self.config = SimpleNamespace(
            method=method,
            needs=METHODS[method],
            cameras=cameras,
            history_len=history,
            oracle_dim=0,
        )
        self.calls: list[tuple[float, int]] = []
        self.observed: list[float] = []
        self.kf_images: list[np.ndarray] = []

    def reset(self, seed: int = 0) -> None:
        self.calls.clear()

    def observe(self, obs_images, t_s):
        self.observed.append(t_s)

    def act(self, obs):
        self.calls.append((obs.t_s, len(obs.keyframe_images)))
        self.kf_images = [k[self.config.cameras[0]] for k in obs.keyframe_images]
        from sim import robot

        return np.tile(robot.HOME, (50, 1)).astype(np.float32)


@pytest.fixture(scope="module")
def env():
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim.env import make_env

    e = make_env("variable_password", image_size=48)
    yield e
    e.close()


def test_policy_sees_keyframes_only_after_the_latency(env):
    from trainer.evaluation.rollout import RolloutConfig, run_episode

    cams = ("/cam_top/image/compressed", "/cam_wrist/image/compressed")
    pol = FakePolicy(cams)
    # fpr 1: every answer is YES, so the only rising edge is the first query (t = 0).
    det = StubDetector(DetectorSettings(fpr=1.0, latency_s=0.3), VP)
    res = run_episode(
        env,
        pol,
        VP,
        5,
        RolloutConfig(execute_steps=5, max_steps=40),
        det,  # type: ignore[arg-type]
    )
    assert res.steps == 40 and res.queries == 2  # t = 0 and 0.5 s at 2 Hz over 0.8 s
    assert [(k.t_ns, k.detected_ns) for k in res.keyframes] == [(0, 300_000_000)]
    before = [n for t, n in pol.calls if t < 0.3 - 1e-9]
    after = [n for t, n in pol.calls if t >= 0.3 - 1e-9]
    assert [t for t, _ in pol.calls][:3] == [0.0, 0.1, 0.2]  # re-plans every 5 steps
    assert before and set(before) == {0} and after and set(after) == {1}
    # The keyframe image is the frame of the query time (t = 0), not of the detection time.
    first = env.reset(seed=5).images[cams[0]]
    assert np.abs(pol.kf_images[0].astype(int) - first.astype(int)).mean() < 6  # JPEG q90


def test_history_policies_observe_every_camera_frame(env):
    from trainer.evaluation.rollout import RolloutConfig, run_episode

    pol = FakePolicy(("/cam_top/image/compressed",), method="naive", history=4)
    res = run_episode(env, pol, VP, 1, RolloutConfig(execute_steps=10, max_steps=30), None)  # type: ignore[arg-type]
    assert res.queries == 0 and res.keyframes == []
    seen = sorted({*pol.observed, *(t for t, _ in pol.calls)})
    # 15 Hz camera frames within 0.6 s: every tick reaches the policy (act or observe).
    ticks = [k / 50 for k in range(30) if (k * 15) // 50 != ((k - 1) * 15) // 50 or k == 0]
    assert set(ticks) <= set(seen)


def test_wilson_and_bootstrap():
    lo, hi = wilson(10, 20)
    assert lo < 0.5 < hi and 0.28 < lo < 0.31 and 0.69 < hi < 0.72
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0
    x = np.asarray([0.0, 0.25, 0.5, 1.0, 1.0, 0.75])
    assert bootstrap_mean(x, 3) == bootstrap_mean(x, 3)
    lo, hi = bootstrap_mean(x, 3)
    assert lo < x.mean() < hi and lo >= 0 and hi <= 1


def test_atomic_write_leaves_no_temp_files(tmp_path):
    p = tmp_path / "eval.json"
    atomic_write_json(p, {"a": 1})
    atomic_write_json(p, {"a": 2})
    assert json.loads(p.read_text()) == {"a": 2}
    assert [f.name for f in tmp_path.iterdir()] == ["eval.json"]


def test_an_eval_json_that_cannot_be_replaced_is_left_as_it_was(tmp_path, monkeypatch):
    p = tmp_path / "eval.json"
    atomic_write_json(p, {"a": 1})

    def full_disk(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("os.replace", full_disk)
    with pytest.raises(OSError):
        atomic_write_json(p, {"a": 2})
    assert json.loads(p.read_text()) == {"a": 1}
    assert [f.name for f in tmp_path.iterdir()] == ["eval.json"]  # no temp file left


def _episode(seed: int, score: float, ended: bool = True) -> EpisodeResult:
    return EpisodeResult(seed, score, score == 1.0, 100, 2.0, [], 4, {}, 2, 1.0, 0.5,
                         task_ended=ended)  # fmt: skip


def test_summary_counts_successes_and_averages_scores():
    results = [_episode(0, 1.0), _episode(1, 1.0), _episode(2, 0.5, ended=False), _episode(3, 1.0)]
    doc = summarize(results, seed=0)
    assert doc["success_rate"] == 0.75 and doc["episodes"] == 4 and doc["task_ended"] == 3
    assert doc["success_ci95"] == list(wilson(3, 4))
    assert doc["score"] == pytest.approx(0.875)
    lo, hi = doc["score_ci95"]
    assert 0.5 <= lo < 0.875 < hi <= 1.0
    empty = summarize([], seed=0)
    assert (empty["success_rate"], empty["episodes"]) == (0.0, 0)


# ------------------------------------------------------------------------ end to end


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """3 tiny recorded variable_password demos, labeled by the stub, and tiny runs."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from labeler.cli import main as label
    from sim.record import record_episode
    from trainer.cli import main as train

    root = tmp_path_factory.mktemp("eval_e2e")
    for seed in range(3):
        assert record_episode("variable_password", seed, root / "eps", image_size=48).path
    assert label([str(root / "eps"), "--task", "variable_password"]) == 0
    out = {}
    for method in ("bpp", "naive", "oracle"):
        out[method] = root / method
        args = [str(root / "eps"), "--task", "variable_password", "--method", method]
        assert train([*args, "--out", str(out[method]), *TINY, "--steps", "2"]) == 0
    return out


def _eval(run: Path, *extra: str) -> dict:
    from trainer.eval_cli import main

    assert main([str(run), "--episodes", "2", "--max-steps", "40", *extra]) == 0
    return json.loads((run / "eval.json").read_text())


@pytest.mark.slow
def test_bpp_eval_end_to_end_is_deterministic_and_complete(runs):
    run = runs["bpp"]
    flags = ("--detector-fpr", "1", "--detector-latency", "0.5", "--seed", "7")
    a = _eval(run, *flags, "--videos", "1")
    b = _eval(run, *flags)
    assert a["results"] == b["results"]
    assert a["schema"] == SCHEMA and a["task"] == "variable_password" and a["method"] == "bpp"
    for key, typ in (
        ("score", float),
        ("success_rate", float),
        ("score_ci95", list),
        ("success_ci95", list),
        ("episodes", int),
        ("policy_step", int),
        ("wall_s", float),
        ("detector", dict),
        ("rollout", dict),
    ):
        assert isinstance(a[key], typ), key
    assert a["policy_step"] == 2 and a["episodes"] == 2
    assert a["detector"] == {"name": "stub", "fpr": 1.0, "fnr": 0.0, "latency_s": 0.5, "seed": 0}
    assert a["rollout"]["image_size"] == 48  # the demos' size, read from the run's episodes
    assert [r["seed"] for r in a["results"]] == [7, 8]
    for r in a["results"]:
        assert r["steps"] == 40 and 0.0 <= r["score"] <= 1.0 and r["success"] is False
        assert r["keyframes"] == [{"query": 0, "t_s": 0.0, "detected_s": 0.5}]
        assert r["answers"] == {"yes": 2, "no": 0, "unknown": 0}  # 0.8 s: queries at 0, 0.5
    lo, hi = a["success_ci95"]
    assert lo == 0.0 and 0 < hi < 1
    media = sorted(a["media"])
    assert media == ["eval_media/episode_7.mp4", "eval_media/filmstrip_7.png"]
    cap = cv2.VideoCapture(str(run / media[0]))
    n, (ok, frame) = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), cap.read()
    cap.release()
    assert ok and n >= 10 and frame.shape[:2] == (48, 96)  # top and wrist side by side
    strip = cv2.imread(str(run / media[1]))
    # The keyframe tile (t = 0) carries the red border: its top-left pixel is red (BGR).
    b_, g_, r_ = (int(v) for v in strip[1, 1])
    assert r_ > 180 and g_ < 90 and b_ < 90


@pytest.mark.slow
def test_bpp_eval_prints_a_line_per_episode_off_a_terminal(runs, capsys):
    from trainer.eval_cli import main

    assert main([str(runs["naive"]), "--episodes", "2", "--max-steps", "20"]) == 0
    lines = [x for x in capsys.readouterr().out.splitlines() if x.startswith("bpp-eval: ")]
    assert [x.split(" seed ")[0] for x in lines] == [
        "bpp-eval: episode 1/2",
        "bpp-eval: episode 2/2",
    ]
    assert "ETA" in lines[0] and "took" in lines[1] and "score" in lines[0]


@pytest.mark.slow
def test_other_methods_evaluate_without_a_detector(runs):
    for method in ("naive", "oracle"):
        doc = _eval(runs[method])
        assert doc["method"] == method and doc["detector"] is None
        assert all(r["queries"] == 0 and r["keyframes"] == [] for r in doc["results"])


def test_bpp_eval_refuses_non_sim_tasks_and_bad_flags(tmp_path, capsys):
    from trainer.cli import main as train
    from trainer.eval_cli import main

    data = make_dataset_dir(tmp_path, n=2, task="marshmallows")
    run = tmp_path / "run"
    args = [str(data), "--task", "marshmallows", "--method", "current", "--out", str(run)]
    assert train([*args, *TINY, "--steps", "1"]) == 0
    capsys.readouterr()
    assert main([str(run), "--episodes", "1"]) == 1
    err = capsys.readouterr().err
    assert "marshmallows" in err and "sim" in err and len(err.strip().splitlines()) == 1
    assert not (run / "eval.json").exists()
    assert main([str(tmp_path / "nothing"), "--episodes", "1"]) == 1
    assert "train first" in capsys.readouterr().err
    assert main([str(run), "--episodes", "0"]) == 2
    with pytest.raises(SystemExit):
        main([str(run), "--detector", "magic"])


@pytest.mark.parametrize(
    ("flags", "line"),
    [
        (["--episodes", "0"], "--episodes must be at least 1"),
        (["--execute-steps", "0"], "--execute-steps must be at least 1"),
        (["--detector-fpr", "1.5"], "--detector-fpr must be a probability within [0, 1], got 1.5"),
        (
            ["--detector-latency", "inf"],
            "--detector-latency must be a finite number of seconds >= 0, got inf",
        ),
        (["--detector-rate", "nan"], "--detector-rate must be positive"),
        (["--timeout", "0"], "--timeout must be a finite number of seconds > 0, got 0.0"),
        (["--videos", "-1"], "--videos must not be negative"),
        (["--max-image-side", "8"], "--max-image-side 8: must be at least 16 pixels"),
        (
            ["--offline", "--keyframe-window", "-1"],
            "--keyframe-window must be finite seconds >= 0, got -1.0",
        ),
    ],
)
def test_bpp_eval_refuses_a_flag_out_of_range_in_one_line(tmp_path, capsys, flags, line):
    """The ranges declared on `EvalFlags` are checked before anything is loaded: one line
    naming the flag, exit status 2."""
    from trainer.eval_cli import main

    assert main([str(tmp_path / "run"), *flags]) == 2
    assert capsys.readouterr().err == f"bpp-eval: {line}\n"


def test_detector_rate_override_sets_the_query_times(env):
    from trainer.evaluation.rollout import RolloutConfig, run_episode

    pol = FakePolicy(("/cam_top/image/compressed",))
    det = StubDetector(DetectorSettings(), VP)
    cfg = RolloutConfig(max_steps=40, query_rate_hz=10.0)
    res = run_episode(env, pol, VP, 2, cfg, det)  # type: ignore[arg-type]
    assert res.queries == 9  # t = 0, 0.1, ..., 0.8 s (the final observation is asked too)
    assert res.answers == {"yes": 0, "no": 9, "unknown": 0}  # the arm held still


def test_eval_defaults_the_detector_latency_to_the_runs_delta_and_warns_otherwise(capsys):
    """A bpp run trained with Delta = 3 s is evaluated at 3 s unless told otherwise; a
    different latency is allowed (the ablation) but said on stderr."""
    from trainer.evaluation.evaluate import matched_detector

    assert matched_detector(DetectorSettings(), 3.0, True).latency_s == 3.0
    assert capsys.readouterr().err == ""
    assert matched_detector(DetectorSettings(latency_s=0.0), 3.0, True).latency_s == 0.0
    assert "differs from the 3 s this run was trained with" in capsys.readouterr().err
    assert matched_detector(DetectorSettings(latency_s=3.0), 3.0, True).latency_s == 3.0
    assert capsys.readouterr().err == ""


def test_the_stub_sees_an_event_that_began_and_ended_between_two_queries():
    from trainer.evaluation.rollout import latch

    held: dict[str, bool] = {}
    for down in (False, True, True, False, False):  # a press between two 2 Hz queries
        held = latch(held, {"button_pressed": down})
    assert held == {"button_pressed": True}
    assert latch({}, {"button_pressed": False}) == {"button_pressed": False}


@pytest.mark.slow
def test_bpp_eval_shift_is_recorded_and_the_policy_acts_after_the_handover(runs):
    doc = _eval(runs["naive"], "--shift", "handover", "--max-steps", "700")
    assert doc["shift"]["name"] == "handover" and doc["shift"]["style"] == "searcher"
    assert sum(doc["shift"]["episodes_by_presses"].values()) == 2
    assert doc["code"]["source_sha256"] and "commit" in doc["code"]
    for r in doc["results"]:
        assert r["shift"]["press"] in (1, 2) and r["scripted_steps"] > 0
        if r["first_act_s"] is not None:  # the policy acted only once it had the controls
            assert r["first_act_s"] >= r["handback_s"]
    plain = _eval(runs["naive"])
    assert plain["shift"] == {"name": "none"}
    assert all(r["shift"] is None and r["scripted_steps"] == 0 for r in plain["results"])


@pytest.mark.slow
def test_probe_setting_gives_the_run_its_scene_and_a_stub_at_its_latency(runs):
    from trainer.evaluation.evaluate import probe_setting
    from trainer.evaluation.online_detectors import StubDetector

    for method in ("bpp", "naive"):
        pol, task, env, det = probe_setting(runs[method])
        try:
            assert (pol.config.method, task.name, env.image_size) == (method, VP.name, 48)
            if method == "bpp":
                assert isinstance(det, StubDetector)
                assert det.settings.latency_s == pol.train_cfg.delta_s
            else:
                assert det is None
        finally:
            env.close()


def test_feature_probe_collects_press_counts_as_an_operator_drives(runs):
    """trainer/evaluation/feature_probe.py: the policy watches a scripted operator, its features are
    recorded with the true press count (every count 0..4 appears, in order)."""
    from sim.env import make_env
    from trainer.evaluation.feature_probe import ProbeSet, Shadow, fit_probe
    from trainer.evaluation.rollout import RolloutConfig, run_episode
    from trainer.policy.loaded import load_policy

    pol = load_policy(runs["naive"])
    env = make_env("variable_password", image_size=48)
    out = ProbeSet()
    try:
        run_episode(env, Shadow(env, pol, "quick", out), VP, 300_000, RolloutConfig(), None)
    finally:
        env.close()
    x, y = out.arrays()
    assert x.shape == (len(y), 2 * pol.train_cfg.d_model) and np.isfinite(x).all()
    assert set(y.tolist()) == {0, 1, 2, 3, 4} and (np.diff(y) >= 0).all()
    assert fit_probe(x, y, 5).accuracy(x, y) > np.bincount(y).max() / len(y)


def test_fit_probe_separates_linearly_separable_counts():
    from trainer.evaluation.feature_probe import fit_probe

    rng = np.random.default_rng(0)
    y = rng.integers(0, 4, 400)
    x = np.c_[y + rng.normal(0, 0.1, 400), rng.normal(0, 1, (400, 3))]
    probe = fit_probe(x[:300], y[:300], 4)
    assert probe.accuracy(x[300:], y[300:]) > 0.95


@pytest.mark.slow
def test_bpp_eval_records_every_rollout_as_an_episode_the_labeler_reads(runs, tmp_path):
    """`--record DIR` writes each rollout as bpp-sim record writes a demo: replaying its
    actions in a fresh env of the same seed gives back its joint states exactly, its
    metadata names the policy, and bpp-label's stub labels it from the ground-truth topic."""
    import sim
    from data_schemas.readers import open_episode
    from labeler.cli import main as label

    roll = tmp_path / "rollouts"
    doc = _eval(runs["bpp"], "--record", str(roll), "--seed", "11")
    files = sorted(roll.glob("*.mcap"))
    assert [f.name for f in files] == ["variable_password_0011.mcap", "variable_password_0012.mcap"]
    for f, r in zip(files, doc["results"], strict=True):
        with open_episode(f) as ep:
            meta = ep.metadata("bpp.episode")
            actions = [np.asarray(m.position) for _, m in ep.reader.iter_topic("/action")]
            states = ep.reader.iter_topic("/joint_states")
            joints = [np.asarray(m.position, np.float32) for _, m in states]
            assert "/bpp/ground_truth" in ep.topics and "/cam_top/image/compressed" in ep.topics
        assert meta["style"] == "policy" and meta["policy_method"] == "bpp"
        assert meta["seed"] == str(r["seed"]) and meta["success"] == "false"  # 40 steps
        assert meta["shift"] == "none" and meta["policy_run"] == str(runs["bpp"])
        assert len(actions) == r["steps"] == 40 and len(joints) == 41
        env = sim.make_env("variable_password", image_size=48)
        obs = env.reset(seed=r["seed"])
        for a, q in zip(actions, joints, strict=False):
            assert np.array_equal(obs.proprio, q)  # exact: the recorded actions drove it
            obs = env.step(a)
        assert np.array_equal(obs.proprio, joints[-1])
        env.close()
    assert label([str(roll), "--task", "variable_password"]) == 0
    assert len(list(roll.glob("*.mcap.variable_password.keyframes.json"))) == 2


def test_bpp_eval_refuses_a_record_folder_that_is_a_file_before_any_rollout(tmp_path, capsys):
    from trainer.eval_cli import main

    (tmp_path / "run").mkdir()
    blocker = tmp_path / "taken"
    blocker.write_text("x")
    assert main([str(tmp_path / "run"), "--record", str(blocker)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"bpp-eval: --record {blocker}: ") and "is a file" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_distilled_detector_online_answers_as_it_labels_the_recorded_rollout(
    runs, tmp_path, monkeypatch
):
    """`bpp-eval --detector vlm --vlm distilled --model DIR` asks the detector online; the
    same detector labeling the recorded rollouts offline (`bpp-label --vlm distilled`) must
    be asked the same queries (times, cameras, current and previous JPEG bytes) and give
    the same answers and keyframes, so a row with the detector in the loop is trained and
    evaluated on one detector, not two. Handover makes the searcher press buttons in view,
    so there is something to detect."""
    import hashlib

    from labeler.cli import main as label
    from trainer.distill.backend import DetectorBackend
    from trainer.distill_cli import main as distill

    asked: list[tuple[str, int, tuple[tuple[str, str, str], ...], str]] = []
    real_ask = DetectorBackend.ask

    async def ask(self, request, timeout_s):
        reply = await real_ask(self, request, timeout_s)
        parts = tuple(
            (p.camera, p.role, hashlib.sha256(p.jpeg).hexdigest()) for p in request.images
        )
        asked.append((request.episode_key, request.t_ns, parts, reply.text))
        return reply

    monkeypatch.setattr(DetectorBackend, "ask", ask)
    eps, det, roll = runs["bpp"].parent / "eps", tmp_path / "det", tmp_path / "roll"
    argv = [str(eps), "--task", "variable_password", "--out", str(det), "--steps", "150"]
    argv += ["--image-size", "48", "--width", "8", "--batch-size", "16", "--threads", "1"]
    assert distill(argv) == 0
    online = ["--detector", "vlm", "--vlm", "distilled", "--model", str(det)]
    doc = _eval(runs["bpp"], *online, "--shift", "handover", "--max-steps", "500",
                "--seed", "31", "--record", str(roll))  # fmt: skip
    assert doc["detector"]["name"] == "vlm" and doc["detector"]["vlm"] == "distilled"
    assert doc["detector"]["model"] == str(det)
    online_asked, asked[:] = list(asked), []
    assert label([str(roll), "--task", "variable_password", *online[2:], "--no-cache"]) == 0
    assert asked  # the labels asked it too

    def by_episode(calls: list) -> list[list]:  # query order within each episode
        keys = list(dict.fromkeys(c[0] for c in calls))
        return sorted(sorted(c[1:] for c in calls if c[0] == k) for k in keys)

    assert by_episode(online_asked) == by_episode(asked)
    assert any(len(c[2]) == 2 for c in asked)  # previous frames were compared too
    yes = 0
    for r in doc["results"]:
        name = f"variable_password_{r['seed']:04d}.mcap.variable_password.keyframes.json"
        side = json.loads((roll / name).read_text())
        offline = [q["answer"] for q in side["queries"]]
        assert r["answers"] == {a: offline.count(a) for a in ("yes", "no", "unknown")}
        seen = [k["t_s"] for k in r["keyframes"]]
        labeled = [k["t_ns"] / NS for k in side["keyframes"]]
        # Online, a keyframe counts once its answer is in, so the labels may add only those
        # whose answers were still out when the episode ended: the last queries' (2 s of
        # them, for a detector stalled on a loaded machine; this one answers in ms).
        assert seen == labeled[: len(seen)]
        last_query_s = side["queries"][-1]["t_ns"] / NS
        assert all(t >= last_query_s - 2.0 for t in labeled[len(seen) :])
        for k in r["keyframes"]:  # usable only after the detector answered (its own latency)
            assert k["detected_s"] > k["t_s"]
        yes += r["answers"]["yes"]
    assert yes > 0  # the comparison saw the detector say YES, not only NO
