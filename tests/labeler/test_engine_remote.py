"""The engine against real SDKs and fake VLM servers on 127.0.0.1: caching, re-asks,
retries, auth stops, rate limits, kill/resume, key hygiene."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from data_schemas.readers import open_episode
from labeler.cli import main
from labeler.vlm.base import STRICT_SUFFIX
from tests.episode_factory import NS
from tests.support.vlm_servers import FakeGeminiServer, FakeOpenAIServer, Fault, ReceivedRequest
from trainer.core.history import default_latency

WRIST = "/cam_wrist/image/compressed"
TASK = ["--task", "drawer_search"]


def truth_answer(episode: Path, events: tuple[tuple[float, float], ...]):  # type: ignore[no-untyped-def]
    """An answer function that says YES when the current wrist frame lies inside an event."""
    with open_episode(episode) as ep:
        times = [int(t) for t in ep.topics[WRIST].times_ns]
        frames = ep.frames(WRIST, times)
    by_bytes = {f.data: t for t, f in frames.items()}

    def answer(req: ReceivedRequest) -> str:
        t = by_bytes.get(req.images[-1], -1) / NS
        return "YES" if any(a <= t < b for a, b in events) else "NO"

    return answer


def openai_args(srv: FakeOpenAIServer, cache: Path, *extra: str) -> list[str]:
    return [
        *TASK,
        "--vlm",
        "openai",
        "--model",
        "fake-vl",
        "--base-url",
        srv.url,
        "--cache",
        str(cache),
        "-q",
        *extra,
    ]


def test_openai_backend_labels_from_the_images(make_episode, tmp_path) -> None:
    events = ((1.5, 3.0), (4.2, 5.5))
    ep = make_episode("ep", "mcap", events=events)
    with FakeOpenAIServer(answer=truth_answer(ep, events)) as srv:
        assert main([str(ep), *openai_args(srv, tmp_path / "c.sqlite")]) == 0
        assert srv.request_count == 7
        sent = srv.images
    s = sc.load(sc.sidecar_path(ep, "drawer_search"))
    assert [k.t_ns for k in s.keyframes] == [2 * NS, 5 * NS]
    assert s.detector.backend == "openai" and s.detector.model == "fake-vl"
    assert all(q.tokens > 0 and not q.cached for q in s.queries)
    # The server is recorded (origin only), so bpp-train counts this loopback model as local.
    assert s.detector.server == srv.url.rsplit("/", 1)[0] and "127.0.0.1" in s.detector.server
    assert default_latency([(s.detector.backend, s.detector.server)]) == 0.0
    with open_episode(ep) as e:
        recorded = {
            f.data for f in e.frames(WRIST, [int(t) for t in e.topics[WRIST].times_ns]).values()
        }
    assert sent and set(sent) <= recorded  # recorded JPEG bytes sent untouched


def test_gemini_backend_end_to_end_and_cache_hits(make_episode, tmp_path, monkeypatch) -> None:
    events = ((1.5, 3.0),)
    ep = make_episode("ep", "bag2_mcap", events=events)
    monkeypatch.setenv("GEMINI_API_KEY", "gk-test")
    cache = tmp_path / "c.sqlite"
    args = [
        str(ep),
        *TASK,
        "--vlm",
        "gemini",
        "--model",
        "gemini-test",
        "--cache",
        str(cache),
        "-q",
    ]
    with FakeGeminiServer(answer=truth_answer(ep, events), api_key="gk-test") as srv:
        assert main([*args, "--base-url", srv.url]) == 0
        assert srv.request_count == 7
        assert main([*args, "--base-url", srv.url, "--force"]) == 0
        assert srv.request_count == 7  # every answer came from the cache
    s = sc.load(sc.sidecar_path(ep, "drawer_search"))
    assert all(q.cached for q in s.queries) and [k.t_ns for k in s.keyframes] == [2 * NS]


def test_unparseable_answers_are_reasked_strictly(make_episode, tmp_path) -> None:
    ep = make_episode("ep", "mcap")

    def answer(req: ReceivedRequest) -> str:
        return "NO" if STRICT_SUFFIX in req.prompt else "The drawer might be open or not."

    with FakeOpenAIServer(answer=answer) as srv:
        assert main([str(ep), *openai_args(srv, tmp_path / "c.sqlite")]) == 0
        assert srv.request_count == 14  # each query asked twice
    s = sc.load(sc.sidecar_path(ep, "drawer_search"))
    assert s.complete and {q.answer for q in s.queries} == {"no"}


def test_always_unparseable_becomes_unknown_and_rerun_retries_only_those(
    make_episode, tmp_path
) -> None:
    ep = make_episode("ep", "mcap")
    bad_times = set()

    def answer(req: ReceivedRequest) -> str:
        key = req.images[-1]
        if key in bad_times:
            return "Hmm, hard to say."
        return "NO"

    with open_episode(ep) as e:
        t3 = e.frame_time_at(WRIST, 3 * NS)
        assert t3 is not None
        bad_times.add(e.frames(WRIST, [t3])[t3].data)
    cache = tmp_path / "c.sqlite"
    with FakeOpenAIServer(answer=answer) as srv:
        assert main([str(ep), *openai_args(srv, cache)]) == 1
        assert srv.request_count == 6 + 3  # one query asked three times
        s = sc.load(sc.sidecar_path(ep, "drawer_search"))
        assert not s.complete and [q.answer for q in s.queries][3] == "unknown"
        bad_times.clear()
        assert main([str(ep), *openai_args(srv, cache)]) == 0
        assert srv.request_count == 9 + 1  # only the unknown query was sent again
    assert sc.load(sc.sidecar_path(ep, "drawer_search")).complete


def test_retryable_faults_are_retried_and_400_is_not(make_episode, tmp_path) -> None:
    ep = make_episode("ep", "mcap", duration_s=3.0)
    faults = [
        Fault.http(429, retry_after="0.2"),
        Fault.http(503),
        Fault.reset(),
        Fault.http(408),
        Fault.invalid_json(),
        Fault.empty(),
    ]
    with FakeOpenAIServer(faults=faults) as srv:
        assert main([str(ep), *openai_args(srv, tmp_path / "c.sqlite", "--concurrency", "1")]) == 0
        assert srv.request_count == 4 + len(faults)
    with FakeOpenAIServer(faults=[Fault.http(400)]) as srv:
        rc = main(
            [str(ep), *openai_args(srv, tmp_path / "c2.sqlite", "--concurrency", "1", "--force")]
        )
        assert rc == 1
        assert srv.request_count == 4  # the rejected query was sent once, never retried
    s = sc.load(sc.sidecar_path(ep, "drawer_search"))
    assert [q.answer for q in s.queries].count("unknown") == 1
    assert "rejected" in next(q.raw for q in s.queries if q.answer == "unknown")


def test_retries_give_up_after_the_limit(make_episode, tmp_path) -> None:
    ep = make_episode("ep", "mcap", duration_s=1.0)
    with FakeOpenAIServer(faults=lambda i, r: Fault.http(500)) as srv:
        rc = main([str(ep), *openai_args(srv, tmp_path / "c.sqlite", "--retries", "2")])
        assert rc == 1
        assert srv.request_count == 2 * 3  # 2 queries x (1 + 2 retries)


def test_hang_is_cut_at_the_timeout(make_episode, tmp_path) -> None:
    ep = make_episode("ep", "mcap", duration_s=1.0)
    with FakeOpenAIServer(faults=[Fault.hang()]) as srv:
        t0 = time.monotonic()
        assert (
            main(
                [
                    str(ep),
                    *openai_args(
                        srv, tmp_path / "c.sqlite", "--timeout", "0.5", "--concurrency", "1"
                    ),
                ]
            )
            == 0
        )
        assert time.monotonic() - t0 < 20  # bounded: the hang did not hold the run
        assert srv.request_count == 3


def test_401_stops_the_run_with_a_key_message(make_episode, tmp_path, monkeypatch, capsys) -> None:
    eps = [make_episode(f"ep{i}", "mcap") for i in range(3)]
    monkeypatch.setenv("OPENAI_API_KEY", "sk-wrong-canary-123")
    with FakeOpenAIServer(api_key="sk-right") as srv:
        rc = main(
            [str(eps[0].parent), *openai_args(srv, tmp_path / "c.sqlite", "--concurrency", "2")]
        )
        assert rc == 1
        assert srv.request_count <= 2 * 2
    err = capsys.readouterr().err
    assert "OPENAI_API_KEY" in err and "sk-wrong-canary-123" not in err
    assert not list(eps[0].parent.glob("*.keyframes.json"))


def test_rpm_limit_spaces_requests(make_episode, tmp_path) -> None:
    ep = make_episode("ep", "mcap", duration_s=4.0)
    with FakeOpenAIServer() as srv:
        assert (
            main(
                [
                    str(ep),
                    *openai_args(srv, tmp_path / "c.sqlite", "--rpm", "300", "--concurrency", "8"),
                ]
            )
            == 0
        )
        arrivals = sorted(srv.arrivals)
    # 300/min = one start every 0.2 s. The first request also opens the connection, so it
    # can arrive late and bunch with the second; from the second on, starts are 0.2 s apart.
    assert len(arrivals) == 5
    assert all(arrivals[k] - arrivals[1] >= 0.2 * (k - 1) - 0.05 for k in range(1, 5))


def test_concurrency_limit_is_global_across_episodes(make_episode, tmp_path) -> None:
    for i in range(4):
        make_episode(f"ep{i}", "mcap", folder=tmp_path / "eps", seed=i)
    with FakeOpenAIServer(latency_s=0.05) as srv:
        assert (
            main(
                [
                    str(tmp_path / "eps"),
                    *openai_args(srv, tmp_path / "c.sqlite", "--concurrency", "3"),
                ]
            )
            == 0
        )
        assert srv.request_count == 28 and srv.max_in_flight == 3


def test_identical_requests_in_flight_share_one_http_request(make_episode, tmp_path) -> None:
    for i in range(3):  # byte-identical episodes: every query has two twins
        make_episode(f"ep{i}", "mcap", folder=tmp_path / "eps")
    with FakeOpenAIServer(latency_s=0.2) as srv:
        rc = main(
            [str(tmp_path / "eps"), *openai_args(srv, tmp_path / "c.sqlite", "--concurrency", "32")]
        )
        assert rc == 0
        assert srv.request_count == 7  # 21 queries, 7 distinct requests
    sidecars = [sc.load(p) for p in sorted((tmp_path / "eps").glob("*.keyframes.json"))]
    assert all(s.complete for s in sidecars)
    assert sum(not q.cached for s in sidecars for q in s.queries) == 7


def test_api_key_never_leaks_into_outputs(make_episode, tmp_path, monkeypatch) -> None:
    canary = "sk-canary-0f9e8d7c6b5a"
    ep = make_episode("ep", "mcap", duration_s=2.0)
    cache = tmp_path / "c.sqlite"
    with FakeOpenAIServer(api_key=canary, faults=[Fault.http(429), Fault.http(500)]) as srv:
        env = {**os.environ, "OPENAI_API_KEY": canary, "PYTHONPATH": str(Path.cwd())}
        proc = subprocess.run(
            [sys.executable, "-m", "labeler.cli", str(ep), *openai_args(srv, cache, "-v")],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "DEBUG" in proc.stderr  # debug logging really was on
    blobs = [proc.stdout, proc.stderr, sc.sidecar_path(ep, "drawer_search").read_text()]
    blobs += [p.read_bytes().decode("latin-1") for p in tmp_path.glob("c.sqlite*")]
    assert all(canary not in b for b in blobs)


@pytest.mark.slow
def test_sigkill_and_resume_costs_at_most_the_in_flight_requests(make_episode, tmp_path) -> None:
    root = tmp_path / "eps"
    eps = [make_episode(f"ep{i}", "mcap", folder=root) for i in range(5)]
    cache = tmp_path / "c.sqlite"
    conc = 4
    with FakeOpenAIServer(latency_s=0.1) as srv:
        cmd = [
            sys.executable,
            "-m",
            "labeler.cli",
            str(root),
            *openai_args(srv, cache, "--concurrency", str(conc)),
        ]
        env = {**os.environ, "PYTHONPATH": str(Path.cwd())}
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and srv.request_count < 12:
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        first = srv.request_count
        assert 0 < first < 35
        assert main([str(root), *openai_args(srv, cache, "--concurrency", str(conc))]) == 0
        total = srv.request_count
    assert total <= 35 + conc  # only requests in flight at the kill were paid twice
    for ep in eps:
        s = sc.load(sc.sidecar_path(ep, "drawer_search"))
        assert s.complete and len(s.queries) == 7
    assert not [p for p in root.iterdir() if p.name.endswith(".tmp")]
