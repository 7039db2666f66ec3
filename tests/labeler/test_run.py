"""The labeling façade (labeler/run.py): a `RunPlan` in, a `RunOutcome` out, `report` to say
it, on real episode files with the stub backend."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from data_schemas.tasks import get_task
from labeler import run as run_mod
from labeler.executors import EXECUTORS
from labeler.executors.base import Executed, ExecutorJob, Items
from labeler.records import LabelConfig
from labeler.run import RunPlan, count_new_requests, quota_line, report, run
from labeler.vlm import configured, make_backend
from labeler.vlm.base import BackendConfig
from labeler.vlm.pricing import Metered
from tests.episode_factory import NS

TASK = get_task("drawer_search")  # 1 Hz, wrist camera, signal drawer_open


def plan_for(tmp_path: Path, **kw: object) -> RunPlan:
    """A stub run with its cache under `tmp_path`; `kw` replaces fields of the plan."""
    backend_cfg = configured("stub", BackendConfig(), TASK)
    plan = RunPlan(
        LabelConfig(task=TASK, rate_hz=TASK.rate_hz),
        "stub",
        backend_cfg,
        make_backend("stub", backend_cfg),
        cache_path=tmp_path / "cache.sqlite",
        quiet=True,
    )
    return dataclasses.replace(plan, **kw)  # type: ignore[arg-type]


@pytest.fixture
def items(make_episode, tmp_path: Path) -> Items:
    """Two episodes in one folder: drawer open 1.5-3.0 s in `a`, 2.5-4.0 s in `b`."""
    folder = tmp_path / "eps"
    folder.mkdir()
    a = make_episode("a", "mcap", folder=folder, events=((1.5, 3.0),))
    b = make_episode("b", "mcap", folder=folder, events=((2.5, 4.0),), camera_offset_s=0.01)
    return [(a, folder), (b, folder)]


def test_a_run_labels_every_episode_and_a_rerun_finds_them_up_to_date(
    items: Items, tmp_path: Path, capsys
) -> None:
    outcome = run(plan_for(tmp_path), items)
    assert [r.status for r in outcome.executed.results] == ["labeled", "labeled"]
    assert outcome.usage.requests == 13 and outcome.wall_s > 0
    edges = [[k.t_ns for k in sc.load(sc.sidecar_path(p, TASK.name)).keyframes] for p, _ in items]
    assert edges == [[2 * NS], [round(3.01 * NS)]]  # b's queries start at its first frame
    assert report(plan_for(tmp_path), outcome, items, had_errors=False) == 0
    out = capsys.readouterr().out
    assert "episodes: 2 labeled, 0 incomplete, 0 skipped" in out and "eps/a.mcap" in out

    again = run(plan_for(tmp_path), items)
    assert [r.status for r in again.executed.results] == ["skipped", "skipped"]
    assert again.usage.requests == 0
    assert report(plan_for(tmp_path), again, items, had_errors=True) == 1  # discovery problems


def test_the_executor_gets_the_plan_whole_and_what_the_run_opened(
    items: Items, tmp_path: Path, monkeypatch
) -> None:
    seen: list[ExecutorJob] = []
    real = EXECUTORS["local"]

    def spy(job: ExecutorJob, its: Items) -> Executed:
        seen.append(job)
        return real(job, its)

    monkeypatch.setitem(EXECUTORS, "local", spy)
    plan = plan_for(tmp_path, spread_days=True)
    run(plan, items)
    (job,) = seen
    assert job.plan is plan and not job.cache_only and job.quota is None
    assert isinstance(job.backend, Metered) and job.backend.inner is plan.backend
    assert job.cache is not None and job.cache.path == plan.cache_path


def test_a_failed_episode_makes_the_report_say_so_and_exit_1(
    items: Items, tmp_path: Path, capsys
) -> None:
    broken = items[0][0].with_name("c.mcap")
    broken.write_bytes(b"not an mcap file")
    its = [*items, (broken, items[0][1])]
    outcome = run(plan_for(tmp_path), its)
    assert [r.status for r in outcome.executed.results] == ["labeled", "labeled", "failed"]
    assert report(plan_for(tmp_path), outcome, its, had_errors=False) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "c.mcap" in err
    assert not sc.sidecar_path(broken, TASK.name).exists()


def test_the_quota_preflight_counts_the_requests_to_send(
    items: Items, tmp_path: Path, capsys
) -> None:
    plan = plan_for(tmp_path, rpd=10, quota_path=tmp_path / "cache.sqlite")
    assert count_new_requests(plan.cfg, plan.backend, None, items) == 13
    outcome = run(plan, items)
    err = capsys.readouterr().err
    assert "quota: 13 requests to send, 10 of 10 left today (UTC): the run stops" in err
    assert outcome.executed.stopped is not None and outcome.usage.requests == 10
    assert report(plan, outcome, items, had_errors=False) == 1


def test_quota_line_says_what_happens_at_the_quota() -> None:
    class Quota:
        limit, spread_days = 100, False

        def remaining(self) -> int:
            return 40

    q = Quota()
    assert quota_line(40, q).endswith(": fits")  # type: ignore[arg-type]
    assert "stops at the quota after ~40 requests" in quota_line(41, q)  # type: ignore[arg-type]
    q.spread_days = True
    assert quota_line(250, q).endswith("~4 days in all")  # type: ignore[arg-type]


def test_the_plan_is_exported_by_the_facade() -> None:
    assert run_mod.RunPlan is RunPlan and "RunPlan" in run_mod.__all__
