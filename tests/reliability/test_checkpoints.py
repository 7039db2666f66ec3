"""Reliability rows 11, 12 and 13: `bpp-train` killed during checkpoint saves, hostile
checkpoint files, and NaN/inf losses, batches and learning rates."""

from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import load_file

from tests.reliability.conftest import DENSE
from tests.trainer.factory import TINY, make_dataset_dir, write_episode, write_sidecar
from trainer.cli import EXIT_NONFINITE, main
from trainer.core.checkpoint import INDEX, CheckpointError, load_checkpoint
from trainer.policy.loaded import load_policy

pytestmark = pytest.mark.slow
TASK = "fixed_password"


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset_dir(tmp_path_factory.mktemp("rel_ckpt"), n=2)


def _args(data: Path, run: Path, *extra: str, method: str = "current") -> list[str]:
    return [str(data), "--task", TASK, "--method", method, "--out", str(run), *TINY, *extra]


def _tensor_files(run: Path) -> list[Path]:
    return sorted(run.glob("*.safetensors"))


def _non_finite(run: Path) -> list[str]:
    """Names of saved tensors (every .safetensors file in `run`) holding NaN/inf."""
    bad = []
    for p in _tensor_files(run):
        for k, v in load_file(str(p)).items():
            if v.dtype.is_floating_point and not bool(torch.isfinite(v).all()):
                bad.append(f"{p.name}:{k}")
    return bad


# ---------------------------------------------------------------- row 11


def _index_step(run: Path) -> int | None:
    try:
        return int(json.loads((run / INDEX).read_text())["step"])
    except (OSError, ValueError, KeyError):
        return None


def _mid_save(run: Path) -> bool:
    """True when the folder shows a save in progress: temp files, or tensor files of a step
    the index does not name yet."""
    step = _index_step(run)
    for p in run.iterdir():
        if p.name.endswith(".tmp") and p.name.startswith("."):
            return True
        if p.suffix == ".safetensors" and step is not None and not p.stem.endswith(f"{step:08d}"):
            return True
    return False


def test_row11_sigkill_during_checkpoint_saves_then_resume(
    data: Path, tmp_path: Path, record_figure
) -> None:
    kills = 30 if DENSE else 10
    run = tmp_path / "run"
    rng = random.Random(11)
    env = {**os.environ, "PYTHONPATH": str(Path.cwd())}
    base = [sys.executable, "-m", "trainer.cli", *_args(data, run, "--threads", "1")]
    # Many steps so no run finishes on its own; a checkpoint every 2 steps.
    cmd = [*base, "--steps", "100000", "--ckpt-every", "2", "--log-every", "1"]
    verified = resumed = mid_save = 0
    failures: list[str] = []
    last_step = 0
    startup_kills = 0
    for i in range(kills):
        if i and rng.random() < 0.3:
            # Also kill a resume while it starts (imports, frame cache, metrics trim).
            early = subprocess.Popen(
                [*cmd, "--resume"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            time.sleep(rng.uniform(0.5, 4.0))
            early.send_signal(signal.SIGKILL)
            early.wait()
            startup_kills += 1
            try:
                load_checkpoint(run)
            except CheckpointError as e:
                failures.append(f"after a startup kill: {e}")
                break
        proc = subprocess.Popen(
            cmd + (["--resume"] if i else []),
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        # A resume counts as succeeded once it has written a checkpoint past the one it loaded.
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            step = _index_step(run)
            if step is not None and step > last_step:
                break
            time.sleep(0.01)
        if proc.poll() is not None or time.monotonic() >= deadline:
            proc.kill()
            _, err = proc.communicate()
            failures.append(f"run {i} never checkpointed past step {last_step}: {err[-300:]!r}")
            break
        resumed += bool(i)
        mode = rng.choice(["save", "save", "random"])
        if mode == "save":  # wait for the next save's temp files, then kill at once
            t_end = time.monotonic() + 30
            while time.monotonic() < t_end and not _mid_save(run):
                pass
        else:
            time.sleep(rng.uniform(0.0, 1.0))
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        mid_save += _mid_save(run)
        try:
            ck = load_checkpoint(run)
        except CheckpointError as e:
            failures.append(f"after kill {i}: {e}")
            break
        if ck.step < last_step:
            failures.append(f"after kill {i}: checkpoint went back from {last_step} to {ck.step}")
        verified += 1
        last_step = ck.step
    # The last resume runs to the end (a few steps past the checkpoint).
    final = subprocess.run(
        [*base, "--steps", str(last_step + 3), "--ckpt-every", "2", "--resume"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    final_ok = final.returncode == 0 and load_checkpoint(run).step == last_step + 3
    temps = [p.name for p in run.iterdir() if p.name.endswith(".tmp")]
    # The run's log survives too: one metrics row per step, none lost or repeated.
    logged = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    log_ok = logged == list(range(last_step + 3))
    ok = (
        not failures
        and verified == kills
        and resumed == kills - 1
        and final_ok
        and not temps
        and log_ok
    )
    record_figure(
        11,
        f"SIGKILL bpp-train x{kills}",
        f"latest checkpoint loaded and verified after {verified}/{kills} kills ({mid_save} "
        f"landed mid-save), and after {startup_kills} more while a resume started; "
        f"{resumed + final_ok}/{kills} resumes succeeded (the last ran to the end, step "
        f"{last_step + 3}); metrics.jsonl {'one row per step' if log_ok else 'DAMAGED'}; "
        f"{len(temps)} temp files left",
        ok,
    )
    assert not failures, failures
    assert verified == kills
    assert final_ok, final.stderr[-1000:]
    assert not temps
    assert log_ok, logged
    assert mid_save > 0, "no kill landed during a save"


# ---------------------------------------------------------------- row 12


class _Sentinel:
    """Unpickling this creates `path` (what a hostile pickle would do, harmlessly)."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (self.path, "w"))


def _retarget(run: Path, kinds: tuple[str, ...], data: bytes, fix_sha: bool) -> None:
    """Replace the tensor files of `kinds` with `data`; `fix_sha` also updates the index
    (an attacker who edits checkpoint.json too)."""
    idx = json.loads((run / INDEX).read_text())
    for kind in kinds:
        (run / idx["files"][kind]["name"]).write_bytes(data)
        if fix_sha:
            idx["files"][kind]["sha256"] = hashlib.sha256(data).hexdigest()
    (run / INDEX).write_text(json.dumps(idx))


def test_row12_hostile_checkpoints_are_refused(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], record_figure
) -> None:
    good = tmp_path / "good"
    assert main(_args(data, good, "--steps", "2")) == 0
    sentinel = tmp_path / "SENTINEL"
    zip_path = tmp_path / "payload.pt"
    torch.save({"x": _Sentinel(str(sentinel))}, zip_path)
    model_bytes = (good / "model-00000002.safetensors").read_bytes()
    flipped = bytearray(model_bytes)
    flipped[len(flipped) // 2] ^= 0x01
    cases: dict[str, tuple[bytes, bool]] = {
        "pickle": (pickle.dumps(_Sentinel(str(sentinel))), True),
        "torch.save zip": (zip_path.read_bytes(), True),
        "bogus header (length)": ((2**40).to_bytes(8, "little") + b"{}", True),
        "bogus header (not JSON)": ((4).to_bytes(8, "little") + b"[[[[", True),
        "tampered tensor (sha256)": (bytes(flipped), False),
    }
    refused: dict[str, str] = {}
    for name, (payload, fix_sha) in cases.items():
        run = tmp_path / name.replace(" ", "_").replace("(", "").replace(")", "")
        shutil.copytree(good, run)
        _retarget(run, ("model", "ema"), payload, fix_sha)
        capsys.readouterr()
        rc = main(_args(data, run, "--steps", "4", "--resume"))
        err = capsys.readouterr().err.strip()
        try:
            load_policy(run)
            policy = "loaded"
        except CheckpointError as e:
            policy = str(e)
        one_line = len(err.splitlines()) == 1 and "Traceback" not in err
        if rc == 1 and one_line and str(run) in err and policy != "loaded":
            refused[name] = err
    # Control: the payload is live, plain pickle.loads would have run it.
    control = tmp_path / "CONTROL"
    pickle.loads(pickle.dumps(_Sentinel(str(control))))
    ok = len(refused) == len(cases) and not sentinel.exists()
    record_figure(
        12,
        "hostile checkpoints via --resume and load_policy",
        f"{len(refused)}/{len(cases)} refused with a one-line CheckpointError "
        f"({', '.join(cases)}); sentinel {'CREATED' if sentinel.exists() else 'never created'}",
        ok,
    )
    assert set(refused) == set(cases), set(cases) - set(refused)
    assert "pickle" in refused["pickle"] and "pickle" in refused["torch.save zip"]
    assert "sha256" in refused["tampered tensor (sha256)"]
    assert not sentinel.exists()
    assert control.exists()


# ---------------------------------------------------------------- row 13


def _metrics(run: Path) -> list[dict[str, Any]]:
    p = run / "metrics.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines()] if p.exists() else []


def test_row13_non_finite_loss_batch_or_lr_stop_within_one_step(
    data: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    record_figure,
) -> None:
    import trainer.train.loop
    from trainer.policy.diffusion import Diffusion

    at = 5  # the step that goes bad; checkpoints every 2 steps before it
    results: dict[str, tuple[int, str, list[str], int | None, list[dict[str, Any]]]] = {}

    def run_case(name: str, dataset: Path, *extra: str) -> None:
        run = tmp_path / name
        capsys.readouterr()
        rc = main(_args(dataset, run, "--steps", "10", "--ckpt-every", "2", *extra))
        err = capsys.readouterr().err
        step = load_checkpoint(run).step if (run / INDEX).exists() else None
        results[name] = (rc, err, _non_finite(run), step, _metrics(run))

    # NaN in the batch at step `at`.
    real_to_device = trainer.train.loop.to_device
    calls = {"n": 0}

    def nan_batch(batch: dict[str, Any], device: Any) -> dict[str, Any]:
        out = real_to_device(batch, device)
        if calls["n"] == at:
            out["actions"] = out["actions"].clone()
            out["actions"][0, 0, 0] = float("nan")
        calls["n"] += 1
        return out

    with monkeypatch.context() as m:
        m.setattr(trainer.train.loop, "to_device", nan_batch)
        run_case("nan_batch", data)
    # NaN loss at step `at` (finite batch).
    real_loss = Diffusion.loss
    lcalls = {"n": 0}

    def nan_loss(self: Diffusion, *a: Any, **kw: Any) -> torch.Tensor:
        out = real_loss(self, *a, **kw)
        lcalls["n"] += 1
        return out * float("nan") if lcalls["n"] == at + 1 else out

    with monkeypatch.context() as m:
        m.setattr(Diffusion, "loss", nan_loss)
        run_case("nan_loss", data)
    # lr = 1e6 from the first step.
    run_case("lr_1e6", data, "--lr", "1e6", "--warmup-steps", "1")
    # A recorded episode whose actions hold a NaN (no injection).
    nan_eps = tmp_path / "nan_eps"
    nan_eps.mkdir()
    write_sidecar(write_episode(nan_eps / "n.mcap", seed=9, nan_action_at=40), TASK, (0.6, 1.6))
    run_case("nan_episode", nan_eps)

    expect_step = {"nan_batch": at, "nan_loss": at, "lr_1e6": 0, "nan_episode": None}
    good: dict[str, bool] = {}
    parts = []
    for name, (rc, err, bad, ck_step, rows) in results.items():
        want = expect_step[name]
        stopped = [ln for ln in err.splitlines() if ln.startswith("bpp-train: stopped")]
        at_step = int(stopped[0].split("step ")[1].split(":")[0]) if stopped else -1
        finite_rows = all(math.isfinite(r["loss"]) and math.isfinite(r["grad_norm"]) for r in rows)
        within = want is None or (at_step == want and all(r["step"] < want for r in rows))
        ckpt_ok = ck_step is None or ck_step <= at_step
        good[name] = rc == EXIT_NONFINITE and within and not bad and finite_rows and ckpt_ok
        parts.append(
            f"{name}: exit {rc} at step {at_step}"
            + (f" (bad from step {want})" if want is not None else "")
            + f", {len(bad)} non-finite tensors saved, last checkpoint {ck_step}"
        )
    record_figure(
        13,
        "NaN batch / NaN loss / lr 1e6 / NaN in an episode",
        "; ".join(parts),
        all(good.values()),
    )
    assert all(good.values()), parts
    # The checkpoints before the bad step stay and verify.
    assert results["nan_batch"][3] == 4 and results["nan_loss"][3] == 4
    assert results["lr_1e6"][3] is None
