"""Online keyframe detection: latency, in-order release, rising edges, stub noise, VLM requests."""

from __future__ import annotations

import numpy as np
import pytest

from data_schemas.tasks import get_task
from trainer.evaluation.online_detectors import (
    DetectorAnswer,
    DetectorError,
    DetectorQuery,
    DetectorSettings,
    OnlineKeyframes,
    StubDetector,
    VlmDetector,
    build_request,
    make_detector,
    next_query_due,
    release_times,
)

NS = 1_000_000_000
VP = get_task("variable_password")


def _run(answers: list[str], latency_s: float, period_ns: int = NS // 2, step_ns: int = NS // 50):
    """Feed `answers` at query times k * period and step a clock; returns the keyframes."""
    tr = OnlineKeyframes()
    k = 0
    t = 0
    while t <= (len(answers) + 10) * period_ns:
        if k < len(answers) and t >= k * period_ns:
            tr.add(t, DetectorAnswer(answers[k], latency_s))  # type: ignore[arg-type]
            k += 1
        tr.advance(t)
        t += step_ns
    return tr.keyframes


def test_answers_arrive_exactly_latency_after_their_query():
    tr = OnlineKeyframes()
    tr.add(0, DetectorAnswer("no", 0.3))
    tr.add(NS // 2, DetectorAnswer("yes", 0.3))
    assert tr.advance(NS // 2 + round(0.3 * NS) - 1) == []
    assert tr.n_released == 1
    (kf,) = tr.advance(NS // 2 + round(0.3 * NS))
    assert (kf.query, kf.t_ns, kf.detected_ns) == (1, NS // 2, NS // 2 + 300_000_000)


def test_zero_latency_is_seen_at_the_query_step():
    kfs = _run(["no", "yes", "no"], 0.0)
    assert [(k.t_ns, k.detected_ns) for k in kfs] == [(NS // 2, NS // 2)]


@pytest.mark.parametrize("latency", [0.0, 0.02, 0.5, 1.3, 3.0])
def test_detected_time_is_query_plus_latency_on_the_step_grid(latency):
    kfs = _run(["no", "yes", "yes", "no", "no", "yes"], latency)
    assert [k.query for k in kfs] == [1, 5]
    for k in kfs:
        assert k.detected_ns == k.t_ns + round(latency * NS)


def test_answers_are_released_in_query_order():
    # The second answer is fast but must wait for the slow first one.
    assert release_times([0, 100, 200], [0.5e-6, 0.0, 1e-7]) == [500, 500, 500]
    assert release_times([0, 100], [0.0, 0.0]) == [0, 100]
    tr = OnlineKeyframes()
    tr.add(0, DetectorAnswer("no", 2.0))
    tr.add(NS // 2, DetectorAnswer("yes", 0.0))
    assert tr.advance(NS) == []  # the yes cannot be an edge until the no before it arrives
    (kf,) = tr.advance(2 * NS)
    assert kf.query == 1 and kf.detected_ns == 2 * NS
    assert tr.released_ns == release_times(tr.query_ns, tr.latencies_s)


def test_unknown_holds_the_previous_value():
    assert [k.query for k in _run(["no", "yes", "unknown", "yes"], 0.0)] == [1]
    assert [k.query for k in _run(["yes", "unknown", "no", "yes"], 0.0)] == [0, 3]
    assert [k.query for k in _run(["no", "unknown", "no"], 0.0)] == []
    assert [k.query for k in _run(["unknown", "yes"], 0.0)] == [1]


def test_yes_at_the_first_query_is_an_edge_and_the_cap_keeps_the_first():
    tr = OnlineKeyframes(cap=2)
    for i, a in enumerate(["yes", "no", "yes", "no", "yes"]):
        tr.add(i * NS, DetectorAnswer(a, 0.0))  # type: ignore[arg-type]
        tr.advance(i * NS)
    assert [k.query for k in tr.keyframes] == [0, 2]


def test_query_schedule_and_increasing_times():
    assert [k for k in range(6) if next_query_due(round(1.0 * NS), k, 2.0)] == [0, 1, 2]
    assert not next_query_due(NS // 2 - 1, 1, 2.0)
    tr = OnlineKeyframes()
    tr.add(5, DetectorAnswer("no", 0.0))
    with pytest.raises(ValueError):
        tr.add(5, DetectorAnswer("no", 0.0))


def _q(t_ns: int, truth: bool) -> DetectorQuery:
    return DetectorQuery(t_ns, {}, None, {"button_pressed": truth})


def _answers(det: StubDetector, truth: bool, episode: int, n: int = 400) -> list[str]:
    det.start_episode(episode)
    return [det.ask(_q(i * NS // 2, truth)).answer for i in range(n)]


def test_stub_is_ground_truth_without_noise():
    det = StubDetector(DetectorSettings(latency_s=0.7), VP)
    det.start_episode(3)
    a = det.ask(_q(0, True))
    assert (a.answer, a.latency_s) == ("yes", 0.7)
    assert det.ask(_q(NS, False)).answer == "no"


def test_stub_noise_is_seeded_and_has_the_asked_rates():
    s = DetectorSettings(fpr=0.2, fnr=0.4, seed=1)
    a = StubDetector(s, VP)
    b = StubDetector(s, VP)
    assert _answers(a, False, 7) == _answers(b, False, 7)  # same seed, same answers
    assert _answers(a, False, 7) != _answers(a, False, 8)  # episodes differ
    other = StubDetector(DetectorSettings(fpr=0.2, fnr=0.4, seed=2), VP)
    assert _answers(a, False, 7) != _answers(other, False, 7)
    fp = _answers(a, False, 7).count("yes") / 400
    fn = _answers(a, True, 7).count("no") / 400
    assert 0.13 < fp < 0.27 and 0.32 < fn < 0.48
    # Order of asking does not matter: the noise depends on (seed, episode, time) only.
    a.start_episode(7)
    late = a.ask(_q(399 * NS // 2, False)).answer
    assert late == _answers(b, False, 7)[399]


def test_stub_refuses_bad_settings_and_signalless_tasks():
    with pytest.raises(DetectorError, match="fpr"):
        StubDetector(DetectorSettings(fpr=1.5), VP)
    with pytest.raises(DetectorError, match="latency"):
        StubDetector(DetectorSettings(latency_s=-1), VP)
    with pytest.raises(DetectorError, match="no ground-truth signal"):
        make_detector(DetectorSettings(), get_task("mug_replacement"))
    with pytest.raises(DetectorError, match="--detector stub"):
        make_detector(DetectorSettings(name="vlm", vlm="stub"), VP)
    with pytest.raises(DetectorError, match="--model"):
        make_detector(DetectorSettings(name="vlm", vlm="openai", base_url="http://x"), VP)
    with pytest.raises(DetectorError, match="unknown detector"):
        make_detector(DetectorSettings(name="nope"), VP)  # type: ignore[arg-type]


def test_online_requests_match_offline_labeling(tmp_path, monkeypatch):
    """build_request on a recorded episode's JPEGs equals what labeler.plan sends."""
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from data_schemas.readers import open_episode
    from labeler.plan import plan_episode
    from sim.record import record_episode

    res = record_episode("variable_password", 0, tmp_path, image_size=48)
    assert res.path is not None
    with open_episode(res.path) as ep:
        plan = plan_episode(ep, VP, "k", VP.rate_hz)
    assert len(plan.cameras) == 1 and "wrist" in plan.cameras[0]
    prev = None
    for req in plan.requests[:4]:
        cur = {p.camera: (p.jpeg, p.t_ns) for p in req.images if p.role == "current"}
        mine = build_request(VP, plan.cameras, req.t_ns, cur, prev, "k")
        assert mine == req
        prev = cur


def test_vlm_detector_asks_a_real_server(monkeypatch):
    from tests.support.vlm_servers import FakeOpenAIServer, ReceivedRequest

    seen: list[ReceivedRequest] = []

    def answer(r: ReceivedRequest) -> str:
        seen.append(r)
        return "Yes." if len(seen) == 2 else "NO"

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    cam = "/cam_wrist/image/compressed"
    imgs = {cam: np.full((32, 32, 3), 90, np.uint8), "/cam_top/image/compressed": None}
    with FakeOpenAIServer(answer=answer, latency_s=0.05) as srv:
        det = VlmDetector(
            DetectorSettings(name="vlm", vlm="openai", model="m", base_url=srv.url), VP
        )
        try:
            det.start_episode(0)
            a0 = det.ask(DetectorQuery(0, imgs, None, {}))  # type: ignore[arg-type]
            a1 = det.ask(DetectorQuery(NS // 2, imgs, None, {}))  # type: ignore[arg-type]
        finally:
            det.close()
    assert (a0.answer, a1.answer) == ("no", "yes")
    assert a1.latency_s >= 0.05  # measured, not configured
    assert [r.n_images for r in seen] == [1, 2]  # previous + current from the second query
    assert VP.prompt.split()[0] in seen[1].prompt
    assert "Previous observation (camera /cam_wrist/image/compressed):" in seen[1].prompt


def test_vlm_detector_gives_unknown_when_the_server_is_gone(monkeypatch):
    import socket

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    det = VlmDetector(
        DetectorSettings(
            name="vlm",
            vlm="openai",
            model="m",
            base_url=f"http://127.0.0.1:{port}/v1",
            timeout_s=2.0,
        ),
        VP,
    )
    try:
        det.start_episode(0)
        cam = "/cam_wrist/image/compressed"
        a = det.ask(DetectorQuery(0, {cam: np.zeros((16, 16, 3), np.uint8)}, None, {}))
    finally:
        det.close()
    assert a.answer == "unknown" and a.raw.startswith("error")


def test_keyframe_loop_keeps_only_the_frames_that_can_still_become_keyframes() -> None:
    """An hour-long loop must not hold every query's frames: once an answer is released
    its edges are final, so only keyframes' and unreleased queries' frames stay."""
    from data_schemas.tasks import get_task
    from trainer.evaluation.keyframe_loop import KeyframeLoop
    from trainer.evaluation.online_detectors import DetectorSettings, make_detector

    task = get_task("variable_password")
    det = make_detector(DetectorSettings(latency_s=1.0), task)
    loop = KeyframeLoop(det, rate_hz=2.0)
    img = {"/cam": np.zeros((4, 4, 3), np.uint8)}
    step_ns = 20_000_000  # 50 Hz
    most = 0
    for i in range(50 * 120):  # two minutes; a press every 10 s, held 1 s
        t_ns = i * step_ns
        pressed = (t_ns // 1_000_000_000) % 10 == 5
        loop.tick(
            t_ns, img, {"/cam": np.full((4, 4, 3), i % 256, np.uint8)}, {task.signal: pressed}
        )
        most = max(most, len(loop.query_images))
    assert len(loop.asked_ns) == 240
    assert len(loop.keyframes) == 12
    assert [int(k[0, 0, 0]) for k in (f["/cam"] for f in loop.keyframe_images)] == [
        (round(k.t_ns / step_ns)) % 256 for k in loop.keyframes
    ]
    assert most <= 4  # 1 s latency at 2 Hz: the unreleased queries, and the one just asked


def test_bpp_eval_backend_flags_reach_the_vlm_detectors_requests(monkeypatch):
    """--media-resolution, --reasoning-effort and --max-image-side (bpp-label's backend
    flags, shared) are in what bpp-eval's vlm detector sends, not dropped on the way."""
    import cv2

    from data_schemas.cli_flags import from_namespace
    from tests.support.vlm_servers import FakeOpenAIServer
    from trainer.eval_cli import EvalFlags, parser

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    cam = "/cam_wrist/image/compressed"
    frame = {cam: np.full((96, 64, 3), 90, np.uint8)}
    with FakeOpenAIServer(record_images=True) as srv:
        argv = ["run", "--detector", "vlm", "--vlm", "openai", "--model", "m"]
        argv += ["--base-url", srv.url, "--media-resolution", "low"]
        argv += ["--reasoning-effort", "minimal", "--max-image-side", "32"]
        settings = from_namespace(EvalFlags, parser().parse_args(argv)).detector_settings()
        assert settings.to_json()["media_resolution"] == "low"  # recorded in eval.json
        det = make_detector(settings, VP)
        try:
            det.start_episode(0)
            det.ask(DetectorQuery(0, frame, None, {}))
        finally:
            det.close()
        (req,) = srv.requests
    assert req.body is not None and req.body["reasoning_effort"] == "minimal"
    parts = [p for m in req.body["messages"] for p in m["content"] if isinstance(p, dict)]
    assert [p["image_url"]["detail"] for p in parts if p["type"] == "image_url"] == ["low"]
    img = cv2.imdecode(np.frombuffer(req.images[0], np.uint8), cv2.IMREAD_COLOR)
    # the longest side shrunk to 32 px, as labeling shrinks recorded frames
    assert img is not None and img.shape[:2] == (32, 21)
