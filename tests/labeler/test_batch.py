"""`--batch` against fake Gemini Batch and OpenAI `/v1/batches` servers on 127.0.0.1:
jobs that succeed, fail partway (a re-run submits only the rest), fail whole, and resume
after the labeler was killed while polling."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from data_schemas.readers import open_episode
from labeler.batch.state import BatchState, JobRecord, state_path
from labeler.cli import main
from labeler.errors import BatchStateError
from tests.episode_factory import NS
from tests.support.batch_servers import FakeGeminiBatchServer, FakeOpenAIBatchServer

WRIST = "/cam_wrist/image/compressed"
TASK = ["--task", "drawer_search"]
EVENTS = ((1.5, 3.0),)


def truth(episode: Path):  # type: ignore[no-untyped-def]
    """Answer YES when the current wrist frame (the last image) lies inside an event."""
    with open_episode(episode) as ep:
        times = [int(t) for t in ep.topics[WRIST].times_ns]
        frames = ep.frames(WRIST, times)
    by_bytes = {f.data: t for t, f in frames.items()}

    def answer(texts: list[str], images: list[bytes]) -> str:
        t = by_bytes.get(images[-1], -1) / NS
        return "YES" if any(a <= t < b for a, b in EVENTS) else "NO"

    return answer


def gemini_args(srv: FakeGeminiBatchServer, cache: Path, *extra: str) -> list[str]:
    return [
        *TASK,
        "--vlm",
        "gemini",
        "--model",
        "gemini-test",
        "--base-url",
        srv.url,
        "--batch",
        "--poll-interval",
        "0.01",
        "--cache",
        str(cache),
        "-q",
        *extra,
    ]


def test_gemini_job_failing_partway_resubmits_only_the_rest(
    make_episode, tmp_path, monkeypatch
) -> None:
    monkeypatch.setenv("GEMINI_API_KEY", "gk-test")
    ep = make_episode("ep", "mcap", events=EVENTS)
    cache = tmp_path / "c.sqlite"
    fates = {2: "error", 4: "missing"}
    with FakeGeminiBatchServer(
        answer=truth(ep), outcome=lambda i: fates.get(i, "ok"), polls_to_end=2
    ) as srv:
        assert main([str(ep), *gemini_args(srv, cache)]) == 1
        first = sc.load(sc.sidecar_path(ep, "drawer_search"))
        assert not first.complete and sum(q.answer == "unknown" for q in first.queries) == 2
        assert srv.requests_received == len(first.queries) == 7
        assert len(BatchState(state_path(cache))) == 0  # ended jobs are forgotten
        assert main([str(ep), *gemini_args(srv, cache)]) == 0
        assert [len(j.requests) for j in srv.jobs.values()] == [7, 2]
        assert main([str(ep), *gemini_args(srv, cache)]) == 0  # up to date: no job
        assert len(srv.jobs) == 2
    s = sc.load(sc.sidecar_path(ep, "drawer_search"))
    assert s.complete and [k.t_ns for k in s.keyframes] == [2 * NS]
    assert s.detector.backend == "gemini" and s.detector.model == "gemini-test"


def test_a_sidecar_of_other_settings_is_asked_again_in_a_batch_not_left_unknown(
    make_episode, tmp_path, monkeypatch
) -> None:
    # Same backend, model and prompt but another rate: the sidecar is not current (the
    # engine's rule), so the batch submits the queries the cache lacks; the cache-only
    # labeling pass after it then finds every answer.
    monkeypatch.setenv("GEMINI_API_KEY", "gk-test")
    ep = make_episode("ep", "mcap", events=EVENTS)
    cache = tmp_path / "c.sqlite"
    with FakeGeminiBatchServer(answer=truth(ep)) as srv:
        assert main([str(ep), *gemini_args(srv, cache)]) == 0
        assert main([str(ep), *gemini_args(srv, cache, "--rate", "2")]) == 0
        sizes = [len(j.requests) for j in srv.jobs.values()]
        assert main([str(ep), *gemini_args(srv, cache, "--rate", "2")]) == 0  # now current
        assert len(srv.jobs) == 2
    s = sc.load(sc.sidecar_path(ep, "drawer_search"))
    assert s.complete and s.detector.rate_hz == 2.0 and len(s.queries) == 13
    assert sizes == [7, 6]  # the new half-second queries; the whole seconds were cached


def test_a_reviewed_sidecar_is_not_sent_to_a_batch(make_episode, tmp_path, monkeypatch) -> None:
    # The engine never relabels a person's review without --force, so its unknown queries
    # are not paid for either.
    monkeypatch.setenv("GEMINI_API_KEY", "gk-test")
    ep = make_episode("ep", "mcap", events=EVENTS)
    cache = tmp_path / "c.sqlite"
    out = sc.sidecar_path(ep, "drawer_search")
    with FakeGeminiBatchServer(
        answer=truth(ep), outcome=lambda i: "error" if i == 2 else "ok"
    ) as srv:
        assert main([str(ep), *gemini_args(srv, cache)]) == 1
        first = sc.load(out)
        sc.save(out, dataclasses.replace(first, review=sc.Review("accepted")), first)
        assert main([str(ep), *gemini_args(srv, cache)]) == 0
        assert len(srv.jobs) == 1
    assert sc.load(out).review.status == "accepted" and not sc.load(out).complete


@pytest.mark.parametrize("lost", [(), (3,)])
def test_gemini_responses_without_metadata_are_placed_by_order(
    lost, make_episode, tmp_path, monkeypatch
) -> None:
    monkeypatch.setenv("GEMINI_API_KEY", "gk-test")
    ep = make_episode("ep", "mcap", events=EVENTS)
    outcome = lambda i: "missing" if i in lost else "ok"  # noqa: E731
    with FakeGeminiBatchServer(answer=truth(ep), echo_metadata=False, outcome=outcome) as srv:
        rc = main([str(ep), *gemini_args(srv, tmp_path / "c.sqlite")])
    s = sc.load(sc.sidecar_path(ep, "drawer_search"))
    if lost:  # with one missing the order cannot be trusted: nothing is placed
        assert rc == 1 and all(q.answer == "unknown" for q in s.queries)
    else:
        assert rc == 0 and s.complete and [k.t_ns for k in s.keyframes] == [2 * NS]


@pytest.mark.slow
def test_gemini_resumes_polling_after_the_labeler_was_killed(make_episode, tmp_path) -> None:
    ep = make_episode("ep", "mcap", events=EVENTS)
    cache = tmp_path / "c.sqlite"
    with FakeGeminiBatchServer(answer=truth(ep)) as srv:
        srv.hold.set()  # the job stays running while the first labeler polls
        env = {**os.environ, "GEMINI_API_KEY": "gk-test"}
        cmd = [sys.executable, "-m", "labeler.cli", str(ep), *gemini_args(srv, cache)]
        proc = subprocess.Popen(cmd, env=env, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 60
            while srv.status_reads < 2 and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.05)
            assert srv.status_reads >= 2, "the labeler never polled its job"
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        assert len(BatchState(state_path(cache))) == 1
        assert not sc.sidecar_path(ep, "drawer_search").exists()
        srv.hold.clear()
        os.environ["GEMINI_API_KEY"] = "gk-test"
        try:
            assert main([str(ep), *gemini_args(srv, cache)]) == 0
        finally:
            del os.environ["GEMINI_API_KEY"]
        assert len(srv.jobs) == 1 and srv.requests_received == 7  # polled, not resubmitted
    assert sc.load(sc.sidecar_path(ep, "drawer_search")).complete


def openai_args(srv: FakeOpenAIBatchServer, cache: Path, *extra: str) -> list[str]:
    return [
        *TASK,
        "--vlm",
        "openai",
        "--model",
        "fake-vl",
        "--base-url",
        srv.url,
        "--batch",
        "--poll-interval",
        "0.01",
        "--cache",
        str(cache),
        "-q",
        *extra,
    ]


def test_openai_batches_partial_then_complete_and_failed_jobs(make_episode, tmp_path) -> None:
    folder = tmp_path / "eps"
    folder.mkdir()
    eps = [
        make_episode(f"ep{i}", "mcap", folder=folder, events=EVENTS, camera_offset_s=0.01 * i)
        for i in range(2)
    ]
    answers = [truth(ep) for ep in eps]

    def answer(texts: list[str], images: list[bytes]) -> str:
        said = {a(texts, images) for a in answers}
        return "YES" if "YES" in said else "NO"

    cache = tmp_path / "c.sqlite"
    fates: dict[int, str] = {}
    with FakeOpenAIBatchServer(answer=answer, outcome=lambda i: fates.get(i, "ok")) as srv:
        srv.fail_jobs = True
        assert main([str(folder), *openai_args(srv, cache)]) == 1
        assert all(
            q.answer == "unknown" for q in sc.load(sc.sidecar_path(eps[0], "drawer_search")).queries
        )
        srv.fail_jobs = False
        n = srv.requests_received  # the failed job's requests (shared frames asked once)
        fates.update({n + 1: "error", n + 3: "missing"})
        assert main([str(folder), *openai_args(srv, cache)]) == 1  # job 2: two answers lost
        assert main([str(folder), *openai_args(srv, cache)]) == 0
        sizes = [len(j.requests) for j in srv.jobs.values()]
    assert sizes == [n, n, 2]
    for ep in eps:
        s = sc.load(sc.sidecar_path(ep, "drawer_search", None, folder))
        # query times start at the first frame (ep1's cameras start 10 ms late)
        assert s.complete and [k.t_ns // (NS // 10) for k in s.keyframes] == [20]


def test_batch_needs_a_remote_backend(make_episode, tmp_path, capsys) -> None:
    ep = make_episode("ep", "mcap")
    assert main([str(ep), *TASK, "--batch", "-q"]) == 2
    assert "--batch needs --vlm gemini or --vlm openai" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flags",
    [["--rpd", "0"], ["--vlm", "openai", "--model", "m", "--batch", "--poll-interval", "0"]],
)
def test_scale_flags_must_be_positive(make_episode, flags, capsys) -> None:
    ep = make_episode("ep", "mcap")
    assert main([str(ep), *TASK, *flags, "-q"]) == 2
    assert "must be positive" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("body", "names"),
    [
        ("{not json", "JSONDecodeError"),
        ('{"jobs": []}', "no 'jobs' object"),
        ('{"jobs": {"abcdef0123456789": {"provider": "gemini"}}}', "missing field 'job_id'"),
        (
            '{"jobs": {"abcdef0123456789": {"provider": "gemini", "job_id": "b/1", "model": "m",'
            ' "n_requests": "ten", "submitted": 0}}}',
            "job abcdef012345: field 'n_requests': expected an integer",
        ),
    ],
)
def test_a_damaged_job_state_names_the_file_the_job_and_the_field(tmp_path, body, names):
    path = tmp_path / "cache.sqlite.batches.json"
    path.write_text(body)
    with pytest.raises(BatchStateError) as e:
        BatchState(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: unreadable batch job state") and names in msg
    assert "delete it to submit the jobs again" in msg


def test_job_state_round_trips(tmp_path):
    path = tmp_path / "s.json"
    rec = JobRecord("openai", "batch_1", "gpt", 12, 1700000000.5)
    BatchState(path).put("d" * 64, rec)
    assert BatchState(path).get("d" * 64) == rec
