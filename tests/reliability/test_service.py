"""Reliability rows 3, 4, 5, 6 and 10: kills, HTTP faults, 429 storms, adversarial
answers and API-key canaries, against the real engine, SDKs and loopback fake servers."""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from labeler.cli import main
from labeler.parse import parse_answer
from labeler.vlm.base import STRICT_SUFFIX
from tests.episode_factory import EpisodeSpec, episode_path, write_episode
from tests.labeler.test_parse import NO, UNREADABLE, YES
from tests.support.fault_matrix import MATRIX
from tests.support.faults import storm
from tests.support.vlm_servers import FakeGeminiServer, FakeOpenAIServer, Fault, ReceivedRequest

pytestmark = pytest.mark.slow
SPEC = EpisodeSpec(duration_s=4.0, camera_hz=5.0, state_hz=10.0, size=16)


def image_answer(req: ReceivedRequest) -> str:
    """Deterministic per image: the same frames always get the same answer."""
    return "YES" if hashlib.sha256(req.images[-1]).digest()[0] % 3 == 0 else "NO"


def make_eps(root: Path, n: int) -> list[Path]:
    return [
        write_episode(
            episode_path(root, f"ep{i:03d}", "mcap"),
            "mcap",
            EpisodeSpec(**{**SPEC.__dict__, "events": ((i % 4, i % 4 + 1.5),), "seed": i}),
        )
        for i in range(n)
    ]


def label_args(srv: FakeOpenAIServer, cache: Path, out: Path, *extra: str) -> list[str]:
    return [
        "--task",
        "drawer_search",
        "--vlm",
        "openai",
        "--model",
        "fake-vl",
        "--base-url",
        srv.url,
        "--cache",
        str(cache),
        "--out",
        str(out),
        "-q",
        *extra,
    ]


def one_query_args(ep: Path, backend: str, url: str, cache: Path, *extra: str) -> list[str]:
    """bpp-label arguments for a one-query episode against a fake server."""
    return [
        str(ep),
        "--task",
        "drawer_search",
        "--vlm",
        backend,
        "--model",
        "m",
        "--base-url",
        url,
        "--cache",
        str(cache),
        "-q",
        *extra,
    ]


def normalized(path: Path) -> str:
    """Sidecar text without the two per-run measurements (latency, cache hit) and the
    file's `generation`, a random id each fresh labeling draws (two runs never share one)."""
    obj = json.loads(path.read_text())
    obj.pop("generation", None)
    for q in obj["queries"]:
        q.pop("latency_ms")
        q.pop("cached")
    return json.dumps(obj, sort_keys=True)


# ---------------------------------------------------------------- row 3


def test_row3_twenty_kills_then_resume_match_an_uninterrupted_run(
    tmp_path: Path, record_figure
) -> None:
    root = tmp_path / "eps"
    eps = make_eps(root, 50)
    n_queries = 50 * 5
    conc = 4
    rng = random.Random(3)
    env = {**os.environ, "PYTHONPATH": str(Path.cwd())}
    with FakeOpenAIServer(answer=image_answer, latency_s=0.03, record_images=False) as srv:
        assert main([str(root), *label_args(srv, tmp_path / "ref.sqlite", tmp_path / "ref")]) == 0
        assert srv.request_count == n_queries
        srv.reset_counters()
        out = tmp_path / "killed"
        cmd = [
            sys.executable,
            "-m",
            "labeler.cli",
            str(root),
            *label_args(srv, tmp_path / "k.sqlite", out, "--concurrency", str(conc)),
        ]
        kills = 0
        while kills < 20:
            before = srv.request_count
            proc = subprocess.Popen(
                cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            target = before + rng.randint(1, 14)
            deadline = time.monotonic() + 30
            while (
                proc.poll() is None and srv.request_count < target and time.monotonic() < deadline
            ):
                time.sleep(0.002)
            if proc.poll() is not None:
                break  # finished before this kill point
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kills += 1
            for p in out.rglob("*.keyframes.json"):
                sc.load(p)  # every sidecar on disk parses after every kill
        assert kills >= 15
        assert (
            main(
                [
                    str(root),
                    *label_args(srv, tmp_path / "k.sqlite", out, "--concurrency", str(conc)),
                ]
            )
            == 0
        )
        extra = srv.request_count - n_queries
    same = sum(
        normalized(sc.sidecar_path(ep, "drawer_search", tmp_path / "ref", root))
        == normalized(sc.sidecar_path(ep, "drawer_search", out, root))
        for ep in eps
    )
    temps = [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    record_figure(
        3,
        "SIGKILL x resume, 50 episodes",
        f"{kills} kills; {same}/50 sidecars identical to the uninterrupted run (all "
        f"fields but the per-run latency_ms/cached); {extra} extra requests "
        f"(limit {kills * conc}); {len(temps)} temp files left",
        extra <= kills * conc and same == 50 and not temps,
    )
    assert extra <= kills * conc, (extra, kills)
    assert same == 50
    assert not temps


# ---------------------------------------------------------------- row 4


@pytest.mark.parametrize("server_cls", [FakeOpenAIServer, FakeGeminiServer])
@pytest.mark.parametrize("case", MATRIX, ids=[c.id for c in MATRIX])
def test_row4_fault_matrix_through_the_engine(
    tmp_path, server_cls, case, monkeypatch, capsys, record_figure
) -> None:
    ep = write_episode(tmp_path / "ep.mcap", "mcap", EpisodeSpec(duration_s=0.2, camera_hz=5))
    retry_after = case.retry_after if case.retry_after is not None else 0.0
    fault = case.fault
    if case.id == "429-retry-after-date":
        fault = Fault.http(429, retry_after="1")  # keep the test short: 1 s, as seconds
        retry_after = 1.0
    elif retry_after > 2.0:
        fault = Fault.http(fault.status, retry_after="2")
        retry_after = 2.0
    monkeypatch.setenv("GEMINI_API_KEY", "k")
    backend = "openai" if server_cls is FakeOpenAIServer else "gemini"
    with server_cls(faults=[fault]) as srv:
        t0 = time.monotonic()
        rc = main(
            one_query_args(
                ep, backend, srv.url, tmp_path / "c.sqlite", "--retries", "3", "--timeout", "2"
            )
        )
        elapsed = time.monotonic() - t0
        arrivals = srv.arrivals
        count = srv.request_count
    err = capsys.readouterr().err
    name = case.error.__name__
    gap = arrivals[1] - arrivals[0] if len(arrivals) > 1 else 0.0
    if name == "RetryableError":
        ok = rc == 0 and count == 2 and gap >= retry_after - 0.05
        figure = f"retried once after {gap:.2f} s (Retry-After {retry_after:g} s), then labeled"
    elif name == "RequestRejected":
        raw = sc.load(sc.sidecar_path(ep, "drawer_search")).queries[0].raw
        ok = rc == 1 and count == 1 and "rejected" in raw
        figure = f"sent {count}x, never retried; query recorded unknown, exit {rc}"
    else:  # AuthError: the run stops with a message about the key
        ok = rc == 1 and count == 1 and "API_KEY" in err
        ok = ok and not sc.sidecar_path(ep, "drawer_search").exists()
        figure = f"run stopped after {count} request, key message, no sidecar, exit {rc}"
    record_figure(4, f"{case.id} ({backend}, {elapsed:.1f} s)", figure, ok)
    assert ok, figure


def test_row4_hang_is_cut_at_the_timeout_and_retried(tmp_path, record_figure) -> None:
    ep = write_episode(tmp_path / "ep.mcap", "mcap", EpisodeSpec(duration_s=0.2, camera_hz=5))
    with FakeOpenAIServer(faults=[Fault.hang()]) as srv:
        t0 = time.monotonic()
        rc = main(one_query_args(ep, "openai", srv.url, tmp_path / "c.sqlite", "--timeout", "1"))
        elapsed = time.monotonic() - t0
        count = srv.request_count
    record_figure(
        4,
        "hang (openai)",
        f"cut at the 1 s timeout, retried: {count} requests, {elapsed:.1f} s, exit {rc}",
        rc == 0 and count == 2,
    )
    assert rc == 0 and count == 2
    assert elapsed >= 1.0  # it waited for the timeout, not less


# ---------------------------------------------------------------- row 5


def test_row5_429_storm_of_30s_at_concurrency_8(tmp_path, record_figure) -> None:
    root = tmp_path / "eps"
    make_eps(root, 10)
    with FakeOpenAIServer(latency_s=0.02) as srv:
        srv.set_faults(storm(Fault.http(429), 30.0))
        t0 = srv_start = time.monotonic()
        rc = main(
            [
                str(root),
                *label_args(srv, tmp_path / "c.sqlite", tmp_path / "out", "--concurrency", "8"),
            ]
        )
        wall = time.monotonic() - t0
        records = srv.requests
    assert rc == 0, "episodes failed during the storm"
    assert wall >= 29.0  # it really waited the storm out
    sidecars = list((tmp_path / "out").rglob("*.keyframes.json"))
    assert len(sidecars) == 10 and all(sc.load(p).complete for p in sidecars)
    # No lockstep: retries (a request whose images were sent before) do not coincide. In
    # lockstep nearly every retry lands within a few ms of another; with full jitter few do.
    seen: set[bytes] = set()
    retries = []
    for r in sorted(records, key=lambda r: r.t):
        key = b"".join(r.images)
        if key in seen and r.t < srv_start + 30.0:
            retries.append(r.t)
        seen.add(key)
    assert len(retries) >= 20
    coincident = sum(
        1
        for i, t in enumerate(retries)
        if (i > 0 and t - retries[i - 1] < 0.003)
        or (i + 1 < len(retries) and retries[i + 1] - t < 0.003)
    )
    record_figure(
        5,
        "429 storm, 30 s, concurrency 8",
        f"10/10 episodes complete, 0 failed; {len(retries)} retries, "
        f"{coincident / len(retries):.0%} within 3 ms of another (lockstep would be "
        f"~100%); run took {wall:.0f} s",
        coincident / len(retries) < 0.25,
    )
    assert coincident / len(retries) < 0.25, (coincident, len(retries))


# ---------------------------------------------------------------- row 6


def test_row6_adversarial_answers_are_never_misread(record_figure) -> None:
    wrong = sum(parse_answer(t) != "yes" for t in YES) + sum(parse_answer(t) != "no" for t in NO)
    misread = sum(parse_answer(t) is not None for t in UNREADABLE)
    n = len(YES) + len(NO) + len(UNREADABLE)
    record_figure(
        6,
        "adversarial answers",
        f"{n} cases: {wrong} wrong YES/NO, {misread} guesses on unreadable text; "
        "hypothesis: the parser never raises (tests/labeler/test_parse.py)",
        wrong == 0 and misread == 0,
    )
    assert len(YES) + len(NO) + len(UNREADABLE) >= 40
    assert wrong == 0 and misread == 0


def test_row6_unparseable_is_reasked_then_unknown(tmp_path, record_figure) -> None:
    ep = write_episode(tmp_path / "ep.mcap", "mcap", EpisodeSpec(duration_s=0.2, camera_hz=5))
    prompts: list[str] = []

    def answer(req: ReceivedRequest) -> str:
        prompts.append(req.prompt)
        return "It could be either."

    with FakeOpenAIServer(answer=answer) as srv:
        rc = main(one_query_args(ep, "openai", srv.url, tmp_path / "c.sqlite"))
    assert rc == 1
    assert len(prompts) == 3 and STRICT_SUFFIX not in prompts[0]
    assert all(STRICT_SUFFIX in p for p in prompts[1:])
    q = sc.load(sc.sidecar_path(ep, "drawer_search")).queries[0]
    record_figure(
        6,
        "unparseable reply",
        f"asked {len(prompts)}x (2 strict re-asks), recorded "
        f"{q.answer!r}, sidecar incomplete, exit {rc}",
        q.answer == "unknown",
    )
    assert q.answer == "unknown"


# ---------------------------------------------------------------- row 10


@pytest.mark.parametrize("backend", ["openai", "gemini"])
def test_row10_api_key_canary_never_appears(tmp_path, backend, record_figure) -> None:
    canary = f"CANARY-{backend}-7f3a9c1e55d0b2"
    ep = write_episode(tmp_path / "ep.mcap", "mcap", SPEC)
    server_cls = FakeOpenAIServer if backend == "openai" else FakeGeminiServer
    var = "OPENAI_API_KEY" if backend == "openai" else "GEMINI_API_KEY"
    env = {**os.environ, var: canary, "PYTHONPATH": str(Path.cwd())}
    outputs: list[str] = []

    def run(url: str, cache: Path, *extra: str) -> subprocess.CompletedProcess[str]:
        cmd = [
            sys.executable,
            "-m",
            "labeler.cli",
            str(ep),
            "--task",
            "drawer_search",
            "--vlm",
            backend,
            "--model",
            "m",
            "--base-url",
            url,
            "--cache",
            str(cache),
            "-v",
            *extra,
        ]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
        outputs.extend([proc.stdout, proc.stderr])
        return proc

    faults = [Fault.http(429), Fault.http(500), Fault.reset(), Fault.http(400)]
    with server_cls(api_key=canary, faults=faults) as srv:
        assert "DEBUG" in run(srv.url, tmp_path / "c.sqlite").stderr
        assert "DEBUG" in run(srv.url, tmp_path / "c.sqlite", "--force").stderr
    with server_cls(api_key="other-key") as srv:  # a 401: the error path and its message
        proc = run(srv.url, tmp_path / "fresh.sqlite", "--force")
        assert proc.returncode == 1 and var in proc.stderr
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    blobs = outputs + [p.read_bytes().decode("latin-1") for p in files]
    hits = sum(b.count(canary) for b in blobs)
    record_figure(
        10,
        f"API-key canary ({backend})",
        f"{hits} occurrences in DEBUG logs, stderr incl. a 401 error, summaries, "
        f"sidecars and the cache ({len(files)} files, 3 runs)",
        hits == 0,
    )
    assert hits == 0
