"""`--executor ray` on a local two-worker Ray cluster: same sidecars as one process, one
global request budget, a killed worker's episode retried without paying twice."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from labeler.cli import main
from tests.support.vlm_servers import FakeOpenAIServer, ReceivedRequest

ray = pytest.importorskip("ray")

pytestmark = pytest.mark.slow

TASK = ["--task", "drawer_search"]


@pytest.fixture(scope="module")
def ray_cluster():  # type: ignore[no-untyped-def]
    """One local cluster with 2 worker CPUs for the whole module (start-up takes seconds)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _folder(make_episode, root: Path, n: int) -> Path:  # type: ignore[no-untyped-def]
    root.mkdir()
    for i in range(n):
        # Frame pixels encode their time: shifted cameras give each episode its own images.
        make_episode(
            f"ep{i}", "mcap", folder=root, events=((1.5 + 0.5 * i, 3.5),), camera_offset_s=0.01 * i
        )
    return root


def _labels(out: Path, folder: Path) -> dict[str, tuple[list[str], list[int]]]:
    found = {}
    for ep in sorted(folder.glob("*.mcap")):
        s = sc.load(sc.sidecar_path(ep, "drawer_search", out, folder))
        assert s.complete
        found[ep.name] = ([q.answer for q in s.queries], [k.t_ns for k in s.keyframes])
    return found


def test_two_workers_write_the_sidecars_one_process_writes(
    ray_cluster, make_episode, tmp_path, capsys
) -> None:
    folder = _folder(make_episode, tmp_path / "eps", 4)
    args = [str(folder), *TASK, "--stub-fpr", "0.2", "--seed", "3", "-q"]
    assert main([*args, "--out", str(tmp_path / "local")]) == 0
    assert main([*args, "--out", str(tmp_path / "ray"), "--executor", "ray"]) == 0
    assert "4 labeled" in capsys.readouterr().out
    local, remote = _labels(tmp_path / "local", folder), _labels(tmp_path / "ray", folder)
    assert len(remote) == 4 and remote == local
    assert any("no" in a and "yes" in a for a, _ in remote.values())


def _grandchildren_running(name: bytes) -> list[int]:
    """Pids of processes titled `name` whose parent's parent is this process (our raylet's
    workers, not those of another cluster on the machine)."""

    def ppid(pid: int) -> int:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return int(f.read().rsplit(b") ", 1)[1].split()[1])

    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                title = f.read()
            if title.startswith(name) and ppid(ppid(int(entry))) == os.getpid():
                found.append(int(entry))
        except (OSError, IndexError, ValueError):
            continue
    return found


def test_killed_worker_episode_is_retried_without_paying_twice(
    ray_cluster, make_episode, tmp_path
) -> None:
    folder = _folder(make_episode, tmp_path / "eps", 4)
    killed: list[int] = []
    lock = threading.Lock()

    def kill_at_sixth(index: int, req: ReceivedRequest) -> None:
        with lock:
            if index == 5 and not killed:
                pids = _grandchildren_running(b"ray::label_one")
                if pids:
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
        return None

    concurrency = 3
    with FakeOpenAIServer(latency_s=0.05, faults=kill_at_sixth) as srv:
        args = [
            str(folder),
            *TASK,
            "--vlm",
            "openai",
            "--model",
            "fake-vl",
            "--base-url",
            srv.url,
            "--cache",
            str(tmp_path / "c.sqlite"),
            "--executor",
            "ray",
            "--concurrency",
            str(concurrency),
            "--timeout",
            "5",
            "-q",
        ]
        assert main(args) == 0
        sent = srv.request_count
        assert srv.max_in_flight <= concurrency  # one budget over both workers
        assert main([*args, "--force"]) == 0  # all answers are in the shared cache
        assert srv.request_count == sent
    assert killed, "no worker was running a task when the sixth request came"
    sidecars = [sc.load(sc.sidecar_path(ep, "drawer_search")) for ep in folder.glob("*.mcap")]
    assert len(sidecars) == 4 and all(s.complete for s in sidecars)
    queries = sum(len(s.queries) for s in sidecars)
    # Only what the dead worker had in flight is asked again.
    assert queries <= sent <= queries + concurrency


def test_gate_state_takes_back_leases_of_dead_holders() -> None:
    """The budget logic without Ray: a dead holder's slot is lent again at once."""
    import asyncio
    import subprocess
    import sys

    from labeler.executors.ray_gate import GateState

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()

    async def scenario() -> tuple[int, int, int]:
        gate = GateState(concurrency=1, rpm=None, lease_s=3600.0, node_id="n1")
        first, _ = await gate.acquire("n1", dead.pid)  # its holder is gone
        second, _ = await asyncio.wait_for(gate.acquire("n1", os.getpid()), 10.0)
        waiting = asyncio.create_task(gate.acquire("n1", os.getpid()))
        await asyncio.sleep(0.05)
        blocked = int(not waiting.done())  # a live holder keeps its slot
        gate.release(second)
        third, _ = await asyncio.wait_for(waiting, 10.0)
        return first, blocked, third

    first, blocked, third = asyncio.run(scenario())
    assert first > 0 and blocked == 1 and third > 0
