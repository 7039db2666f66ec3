"""The `bpp-label` flags as one frozen dataclass (`LabelFlags`): each field is one flag, its
metadata the help, so a new flag is one field, and the parser is generated from the fields
(`add_flags`; `bpp-label score` builds its `ScoreFlags` the same way).

Field names are the flag names (`task_file` is `--task-file`); the annotation gives the
type, choices and action as `data_schemas.cli_flags` maps them (`bool`: a switch,
`tuple[str, ...]`: repeatable, `Literal[...]`: the choices), and each flag defaults to its
field's default. Help texts may name `{backends}` and `{cache}`, filled in when the parser
is built (the VLM backends installed, the default cache path). The flag names are part
of the command contract (docs/design.md, Commands).
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar, cast, dataclass_transform

from data_schemas.cli_flags import flag_kwargs, namespace_values, parser_default
from data_schemas.tasks import Task
from labeler.executors.base import ExecutorName
from labeler.records import LabelConfig
from labeler.vlm import configured
from labeler.vlm.base import BackendConfig
from labeler.vlm.pricing import EFFORTS, MEDIA_RESOLUTIONS

T = TypeVar("T")


def flag(
    default: Any,
    help: str,
    *,
    metavar: str | None = None,
    choices: Sequence[str] | None = None,
    short: str | None = None,
) -> Any:
    """A dataclass field that is one command-line flag (see the module docstring)."""
    meta = {"help": help, "metavar": metavar, "choices": choices, "short": short}
    return field(default=default, metadata=meta)


@dataclass_transform(frozen_default=True, field_specifiers=(field, flag))
def flag_set(cls: type[T]) -> type[T]:
    """A frozen dataclass whose fields are made with `flag` (one flag each)."""
    return dataclass(frozen=True)(cls)


@flag_set
class LabelFlags:
    """What `bpp-label` was told, as parsed (resolved into a run by `labeler.cli`)."""

    paths: tuple[Path, ...] = flag(
        (),
        "episodes (*.mcap, *.bag, ROS 2 bag folders, ALOHA *.hdf5, LeRobot datasets) "
        "or folders to search",
        metavar="PATH",
    )
    task: str = flag("", "built-in task name (or the name in --task-file); required")
    task_file: Path | None = flag(
        None, "custom task as TOML ([task] table); default: none", metavar="FILE"
    )
    vlm: str = flag(
        "stub",
        "backend: {backends} (default: stub, which answers from sim ground truth)",
    )
    model: str = flag("", "model name (backend default when omitted)")
    base_url: str | None = flag(
        None,
        "server URL (OpenAI-compatible servers, Gemini proxies); default: the provider's",
        metavar="URL",
    )
    camera: tuple[str, ...] = flag(
        (),
        "image topic to show the VLM (repeatable; default: the task's cameras, wrist cameras "
        "for most tasks)",
        metavar="TOPIC",
    )
    rate: float | None = flag(None, "query rate (default: the task's)", metavar="HZ")
    concurrency: int = flag(
        8, "requests in flight at once, over all episodes (default 8)", metavar="N"
    )
    rpm: float | None = flag(None, "at most N requests per minute (default: no limit)", metavar="N")
    rpd: int | None = flag(
        None,
        "at most N requests per UTC day, counted across runs in the cache file; the run says "
        "up front when it will not fit and stops at the quota, resumable (default: no limit)",
        metavar="N",
    )
    spread_days: bool = flag(
        False,
        "with --rpd: at the quota, wait for the next UTC day and go on instead of stopping",
    )
    executor: ExecutorName = flag(
        "local",
        "local: this process (default); ray: episodes as Ray tasks over a cluster, one global "
        "request budget (pip install 'bpp[scale]')",
    )
    ray_address: str | None = flag(
        None,
        "Ray cluster to join (e.g. auto or ray://host:10001); default: a local one",
        metavar="ADDR",
    )
    batch: bool = flag(
        False,
        "gemini/openai: send uncached queries as batch jobs (cheaper, slower), resume them on "
        "re-runs, then write sidecars from the cache",
    )
    poll_interval: float = flag(
        30.0, "--batch: seconds between job status checks (default 30)", metavar="S"
    )
    timeout: float = flag(60.0, "per-request timeout, seconds (default 60)", metavar="S")
    retries: int = flag(
        5,
        "retries per request on 408/429/5xx/timeouts/connection errors (default 5)",
        metavar="N",
    )
    out: Path | None = flag(
        None,
        "write sidecars under DIR, mirroring relative paths, for read-only datasets "
        "(default: beside each episode)",
        metavar="DIR",
    )
    force: bool = flag(False, "relabel everything, even up-to-date and human-reviewed episodes")
    cache: Path | None = flag(None, "response cache (SQLite; default {cache})", metavar="PATH")
    no_cache: bool = flag(False, "do not read or write the cache")
    dry_run: bool = flag(
        False, "count queries, images and estimated tokens; send and write nothing"
    )
    max_image_side: int | None = flag(
        None,
        "shrink images larger than PX before sending (default: send as recorded)",
        metavar="PX",
    )
    media_resolution: str | None = flag(
        None,
        "image detail the model reads (gemini media_resolution: 280/560/1120 tokens an image "
        "on Gemini 3; openai detail: low/auto/high); default: the provider's",
        choices=MEDIA_RESOLUTIONS,
    )
    reasoning_effort: str | None = flag(
        None,
        "thinking (gemini 3 thinking_level, 2.5 thinking_budget; openai reasoning_effort); "
        "billed as output; default: the model's",
        choices=EFFORTS,
    )
    price_in: float | None = flag(
        None,
        "price per million input tokens for the cost estimate (default: the built-in table "
        "in labeler/vlm/pricing.py)",
        metavar="USD",
    )
    price_out: float | None = flag(
        None,
        "price per million output (and thinking) tokens for the cost estimate (default: "
        "the built-in table)",
        metavar="USD",
    )
    stub_fpr: float = flag(
        0.0, "stub: probability of YES when the truth is NO (default 0)", metavar="P"
    )
    stub_fnr: float = flag(
        0.0, "stub: probability of NO when the truth is YES (default 0)", metavar="P"
    )
    stub_latency: float = flag(0.0, "stub: seconds per answer (default 0)", metavar="S")
    seed: int = flag(0, "seed of the stub's noise and of retry jitter (default 0)", metavar="N")
    quiet: bool = flag(False, "no progress bar (or progress lines in a log)", short="-q")
    verbose: bool = flag(False, "debug logging", short="-v")

    def label_config(self, task: Task) -> LabelConfig:
        """The engine's settings for `task` (its rate unless --rate; a camera named twice is
        shown once)."""
        return LabelConfig(
            task=task,
            rate_hz=self.rate or task.rate_hz,
            cameras=tuple(dict.fromkeys(self.camera)),
            concurrency=self.concurrency,
            rpm=self.rpm,
            timeout_s=self.timeout,
            retries=self.retries,
            out_dir=self.out,
            force=self.force,
            dry_run=self.dry_run,
            max_image_side=self.max_image_side,
            seed=self.seed,
            episode_window=max(4, self.concurrency // 4),
        )

    def backend_config(self, task: Task) -> BackendConfig:
        """The backend's settings for `task`, its key from the environment."""
        cfg = BackendConfig(
            model=self.model,
            base_url=self.base_url,
            stub_fpr=self.stub_fpr,
            stub_fnr=self.stub_fnr,
            stub_latency_s=self.stub_latency,
            seed=self.seed,
            max_image_side=self.max_image_side,
            media_resolution=self.media_resolution,
            reasoning_effort=self.reasoning_effort,
        )
        return configured(self.vlm, cfg, task)


def add_flags(p: argparse.ArgumentParser, cls: type, fill: Mapping[str, str]) -> None:
    """Add one argument per field of the dataclass `cls` to `p`, in field order; a field
    named `paths` is the positional PATH... argument. `fill` completes the help texts."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        meta = f.metadata
        kw: dict[str, Any] = {"help": meta["help"].format(**fill)}
        if meta["metavar"] is not None:
            kw["metavar"] = meta["metavar"]
        if f.name == "paths":
            p.add_argument("paths", nargs="+", type=Path, **kw)
            continue
        kw |= flag_kwargs(hints[f.name], f.default, f"{cls.__name__}.{f.name}")
        kw["default"] = parser_default(f.default)
        if meta["choices"] is not None:
            kw["choices"] = meta["choices"]
        names = [n for n in (meta["short"], "--" + f.name.replace("_", "-")) if n]
        p.add_argument(*names, **kw)


def from_namespace(cls: type[T], ns: argparse.Namespace) -> T:
    """The `cls` instance of the parsed arguments `ns` (repeatable flags as tuples)."""
    return cls(**namespace_values(ns, (f.name for f in dataclasses.fields(cast(Any, cls)))))
