"""Optional experiment logging: `bpp-train --log tensorboard|wandb` (off by default).

metrics.jsonl and loss.png are always written; these send the same rows (every
`log_every` steps, and the held-out error at each checkpoint) to TensorBoard
(`RUN_DIR/tensorboard/`, `tensorboard --logdir RUN_DIR`) or Weights & Biases (project
`bpp`, the run named after RUN_DIR, its config the run's). Each lives behind an extra and is
imported only when asked for; a missing one is one line naming the `pip install` to run,
said before any episode is read (`missing_extra`).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, Protocol, get_args

from data_schemas.errors import BppError

LogName = Literal["none", "tensorboard", "wandb"]
LOG_NAMES: tuple[LogName, ...] = get_args(LogName)


class ExperimentLog(Protocol):
    """Where a run's scalars go besides metrics.jsonl."""

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        """Log `values` (name -> number) at optimizer step `step`."""

    def close(self) -> None: ...


class _TensorBoard:
    def __init__(self, run_dir: Path, config: Mapping[str, Any]) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self._w = SummaryWriter(log_dir=str(run_dir / "tensorboard"))
        self._w.add_text("config", "\n".join(f"    {k}: {v}" for k, v in config.items()))

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        for name, value in values.items():
            self._w.add_scalar(name, value, step)
        self._w.flush()  # a killed run keeps what it logged, as metrics.jsonl does

    def close(self) -> None:
        self._w.close()


class _Wandb:
    def __init__(self, run_dir: Path, config: Mapping[str, Any]) -> None:
        import wandb

        self._run = wandb.init(
            project="bpp", name=run_dir.name, dir=str(run_dir), config=dict(config)
        )

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        self._run.log(dict(values), step=step)

    def close(self) -> None:
        self._run.finish()


#: Each logger, the module it needs and the extra that installs it.
LOGGERS: dict[str, tuple[type, str, str]] = {
    "tensorboard": (_TensorBoard, "tensorboard", "tensorboard"),
    "wandb": (_Wandb, "wandb", "wandb"),
}


class ExperimentLogError(BppError):
    """An experiment logger that cannot be used (its extra is not installed)."""


def missing_extra(name: str) -> str | None:
    """Why `--log name` cannot work (one line with the install command), else None. Looks
    the module up without importing it."""
    if name == "none":
        return None
    _cls, module, extra = LOGGERS[name]
    if importlib.util.find_spec(module) is None:
        return f"--log {name} needs {module}: pip install 'bpp[{extra}]'"
    return None


def open_log(name: str, run_dir: Path, config: Mapping[str, Any]) -> ExperimentLog | None:
    """The logger called `name` for the run in `run_dir` (None for `none`). Raises
    ExperimentLogError when its extra is missing."""
    problem = missing_extra(name)
    if problem is not None:
        raise ExperimentLogError(problem)
    if name == "none":
        return None
    cls, _module, _extra = LOGGERS[name]
    log: ExperimentLog = cls(run_dir, config)
    return log
