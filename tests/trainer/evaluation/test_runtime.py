"""trainer/evaluation/runtime.py: the robot runtime asks its detector in the background,
never waits for it, and conditions on a keyframe only once its answer has landed."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from tests.trainer.factory import TINY
from trainer.evaluation.online_detectors import DetectorError, DetectorSettings
from trainer.policy.observation import Observation

NS = 1_000_000_000
#: The reply delay of the fake VLM, s (a remote VLM's latency).
REPLY_DELAY_S = 3.0


@pytest.fixture(scope="module")
def bpp_run(dataset_dir, tmp_path_factory):
    from trainer.cli import main

    out = tmp_path_factory.mktemp("runtime") / "bpp"
    args = [str(dataset_dir), "--task", "fixed_password", "--method", "bpp", "--out", str(out)]
    assert main([*args, *TINY, "--steps", "2"]) == 0
    return out


def _obs(cams, value: int, **kw):
    from trainer.evaluation.runtime import RobotObservation

    imgs = {c: np.full((40, 40, 3), value, np.uint8) for c in cams}
    kw.setdefault("signals", {"button_pressed": False})  # what the stub answers from
    return RobotObservation(images=imgs, proprio=[0.1, 0.2, 0.3], **kw)


def test_step_never_waits_for_the_vlm_and_uses_a_keyframe_once_its_reply_landed(
    bpp_run, monkeypatch
):
    from tests.support.vlm_servers import FakeOpenAIServer, ReceivedRequest
    from trainer.evaluation.runtime import Runtime, RuntimeOptions
    from trainer.policy.loaded import load_policy

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    release = threading.Event()

    def answer(r: ReceivedRequest) -> str:
        # Held until the test has stepped with the query outstanding; then the 3 s delay.
        release.wait(60.0)
        return "YES"

    # 0.1 Hz: one query (t = 0) in this test; every step plans (execute_steps=1).
    opts = RuntimeOptions(execute_steps=1, query_rate_hz=0.1)
    with FakeOpenAIServer(answer=answer, latency_s=REPLY_DELAY_S) as srv:
        det = DetectorSettings(name="vlm", vlm="openai", model="m", base_url=srv.url)
        with Runtime.load(bpp_run, detector=det, options=opts) as rt:
            cams = rt.config.cameras
            task_vector = [1.0, 0.0]
            rt.reset(task_vector)
            t0 = time.monotonic()
            first = rt.step(_obs(cams, 10), 0.0)
            steps = [first]
            # The query is out and cannot be answered before `release`: steps go on.
            for k in range(1, 5):
                steps.append(rt.step(_obs(cams, 10 + k), k / 50))
                assert rt.policy.last_input is not None
                assert not rt.policy.last_input["kf_valid"].any()
            assert rt.queries == 1 and rt.pending == 1 and rt.worker is not None
            assert rt.worker.in_flight == 1 and not rt.wait_for_answers(1, 0.0)
            assert all(c.keyframes == 0 and c.fresh for c in steps)
            assert first.actions.shape == (8, 3) and np.isfinite(first.actions).all()
            release.set()
            # Steps while the 3 s reply is on its way still return without it.
            mid = rt.step(_obs(cams, 20), 5 / 50)
            assert mid.keyframes == 0 and rt.keyframes == []
            assert rt.wait_for_answers(1, 60.0)
            assert srv.request_count == 1 and srv.requests[0].n_images == 1
            t_s = time.monotonic() - t0  # the caller's clock: wall time since reset
            assert t_s >= REPLY_DELAY_S
            rt.policy.reseed(7)
            obs = _obs(cams, 30)
            got = rt.step(obs, t_s)
            assert got.keyframes == 1 and got.fresh and got.start_s == t_s
            (kf,) = rt.keyframes
            assert (kf.query, kf.t_ns) == (0, 0) and kf.detected_ns == round(t_s * NS)
            # The keyframe image is the frame of the query time (t = 0), value 10.
            (kf_img,) = rt.keyframe_images
            assert all(int(kf_img[c].max()) == 10 for c in cams)
            assert rt.policy.last_input is not None
            assert rt.policy.last_input["kf_valid"].sum() == 1

    # The runtime's chunk is LoadedPolicy's for the same inputs.
    ref = load_policy(bpp_run)
    ref.reset(7)
    seen = Observation(obs.images, obs.proprio, task_vector, [kf_img], t_s=t_s)
    assert np.array_equal(got.actions, ref.act(seen))
    ref.reset(7)
    assert not np.array_equal(got.actions, ref.act(replace(seen, keyframe_images=())))


def test_a_stub_answer_waits_for_its_latency_on_the_callers_clock(bpp_run):
    """The stub answers at once but reports the run's latency (0.5 s): its keyframe enters
    at the first step at or after query time + 0.5 s, as in bpp-eval."""
    from trainer.evaluation.runtime import Runtime, RuntimeOptions

    det = DetectorSettings(name="stub")  # latency unset: the run's Delta
    with Runtime.load(bpp_run, detector=det, options=RuntimeOptions()) as rt:
        cams = rt.config.cameras
        rt.reset([0.0, 1.0])
        sig = {"button_pressed": True}
        rt.step(_obs(cams, 1, signals=sig), 0.0)
        assert rt.wait_for_answers(1, 30.0)
        seen = []
        for k in range(1, 30):
            rt.step(_obs(cams, 1, signals=sig, fresh=False), k / 50)
            seen.append((k, len(rt.keyframes)))
        assert [k for k, n in seen if n == 0][-1] == 24 and dict(seen)[25] == 1
        (kf,) = rt.keyframes
        assert (kf.t_ns, kf.detected_ns) == (0, NS // 2)
        # A new episode forgets them.
        rt.reset([0.0, 1.0])
        assert rt.keyframes == [] and rt.queries == 0


def test_a_rejected_key_stops_the_control_loop_with_the_detectors_error(bpp_run, monkeypatch):
    from tests.support.vlm_servers import FakeOpenAIServer
    from trainer.evaluation.runtime import Runtime

    monkeypatch.setenv("OPENAI_API_KEY", "wrong")
    with FakeOpenAIServer(api_key="right") as srv:
        det = DetectorSettings(name="vlm", vlm="openai", model="m", base_url=srv.url)
        with Runtime.load(bpp_run, detector=det) as rt:
            cams = rt.config.cameras
            rt.reset([1.0, 0.0])
            rt.step(_obs(cams, 0), 0.0)  # the query goes out; the step does not wait
            assert rt.wait_for_answers(1, 30.0)
            with pytest.raises(DetectorError, match="openai"):
                rt.step(_obs(cams, 0), 0.02)


def test_steps_follow_the_chunk_and_misuse_is_refused(bpp_run):
    from trainer.evaluation.runtime import Runtime, RuntimeUseError

    with Runtime.load(bpp_run, detector=DetectorSettings(name="stub")) as rt:
        cams = rt.config.cameras
        with pytest.raises(RuntimeUseError, match="reset"):
            rt.step(_obs(cams, 0), 0.0)
        rt.reset([1.0, 0.0])
        a = rt.step(_obs(cams, 0), 0.0)
        # The whole chunk (8 actions at 50 Hz) is handed out, one a step, before a new plan.
        later = [rt.step(_obs(cams, 0), k / 50) for k in range(1, 9)]
        assert a.fresh and a.index == 0 and np.array_equal(a.action, a.actions[0])
        assert [c.index for c in later] == [1, 2, 3, 4, 5, 6, 7, 0]
        assert all(c.actions is a.actions and not c.fresh for c in later[:7])
        assert np.array_equal(later[2].action, a.actions[3])
        assert later[-1].fresh and later[-1].start_s == 8 / 50
        with pytest.raises(RuntimeUseError, match="backwards"):
            rt.step(_obs(cams, 0), 0.1)
