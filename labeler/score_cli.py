"""`bpp-label score`: detector keyframes against reviewed labels or sim ground truth.

```
bpp-label score PATH... --task T [--task-file F] [--against reviewed|ground-truth]
                [--tau S] [--out DIR] [--json FILE] [--compare SPEC ...]
```

Without `--compare`, the detector is what the sidecars at PATH (or under `--out DIR`) hold:
the rising edges of their query answers, i.e. the VLM's keyframes before any review. Against
`reviewed`, the reference is the same sidecars' keyframes after a person accepted or edited
them (unreviewed episodes are skipped); against `ground-truth`, the rising edges of the
task's `/bpp/ground_truth` signal at the task's query times.

With `--compare SPEC` (repeatable), each SPEC is labeled afresh by the labeler engine, in
process, into a temporary folder (the real sidecars are never touched), through the shared
response cache, and scored against the same reference: one row per variant. A SPEC is

- `prompts/v2.toml`: a task file (the default backend `--vlm`/`--model`),
- `BACKEND[:MODEL]`: e.g. `gemini:gemini-2.5-flash`, `detector:detectors/fixed_password`,
- or `key=value,...` with keys label, task_file, vlm, model, base_url, rate, stub_fpr,
  stub_fnr, seed, max_image_side, media_resolution, reasoning_effort.

Each variant's row also shows its cost beside its quality: `est_cost`, what labeling these
episodes with it costs (`labeler.vlm.pricing`: image tokens by backend and media resolution,
output by reasoning effort, the price table or `--price-in`/`--price-out`), and `billed`, what
this run's requests were billed by the tokens the provider reported (answers served from the
cache cost nothing).

Exit status: 0 scored; 1 nothing could be scored, or a variant failed on some episode;
2 usage error.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from data_schemas import sidecar as sc
from data_schemas.cli_flags import (
    add_flags,
    command_parser,
    flag,
    flag_set,
    parse_command,
    shared,
)
from data_schemas.errors import BppError
from data_schemas.tasks import Task, get_task
from labeler import scoring
from labeler.cache import default_cache_path
from labeler.errors import RunStopped, ScoreError
from labeler.flags import BackendFlags
from labeler.records import LabelConfig
from labeler.report import printable, usage_error
from labeler.scoring import ground_truth_of
from labeler.vlm import configured, make_backend
from labeler.vlm.base import BackendConfig
from labeler.vlm.pricing import (
    EFFORTS,
    MEDIA_RESOLUTIONS,
    Usage,
    bills_tokens,
    estimate,
    money,
    price_for,
    text_tokens,
)

PROG = "bpp-label score"


@dataclass(frozen=True)
class Variant:
    """One `--compare` entry: a task (prompt) and a backend, labeled into a temp folder."""

    label: str
    task: Task
    vlm: str
    model: str = ""
    base_url: str | None = None
    rate_hz: float | None = None
    stub_fpr: float = 0.0
    stub_fnr: float = 0.0
    seed: int = 0
    max_image_side: int | None = None
    media_resolution: str | None = None
    reasoning_effort: str | None = None


@dataclass
class VariantUsage:
    """What labeling a variant took: queries and images asked, tokens billed this run."""

    queries: int = 0
    images: int = 0
    billed: Usage = field(default_factory=lambda: Usage(0, 0, 0))
    model: str = ""

    def cost_cells(
        self, v: Variant, price_in: float | None, price_out: float | None
    ) -> tuple[str, str]:
        """(estimated cost of labeling with `v`, cost billed this run) as table cells."""
        if not bills_tokens(v.vlm):
            return "$0", "$0"
        price = price_for(self.model, price_in, price_out)
        if price is None:
            return "?", "?"
        est = estimate(
            v.vlm,
            self.model,
            v.media_resolution,
            v.reasoning_effort,
            self.queries,
            self.images,
            text_tokens(v.task.full_prompt, ["Current observation to label (camera x):"] * 2),
        )
        return money(est.cost(price)), money(self.billed.cost(price))

    def cost_json(self, est: str, billed: str) -> dict[str, Any]:
        """The `cost` entry of a variant in --json."""
        return {
            "est_usd": est,
            "billed_usd": billed,
            "requests": self.billed.requests,
            "tokens_in": self.billed.tokens_in,
            "tokens_out": self.billed.tokens_out,
        }


SPEC_KEYS = (
    "label",
    "task_file",
    "vlm",
    "model",
    "base_url",
    "rate",
    "stub_fpr",
    "stub_fnr",
    "seed",
    "max_image_side",
    "media_resolution",
    "reasoning_effort",
)


def parse_spec(spec: str, task: Task, vlm: str, model: str, base_url: str | None) -> Variant:
    """A `--compare` SPEC as a `Variant` (defaults from the main flags). Raises BppError."""
    kv: dict[str, str] = {}
    if "=" in spec:
        for part in spec.split(","):
            key, sep, value = part.partition("=")
            key = key.strip()
            if not sep or key not in SPEC_KEYS:
                raise BppError(
                    f"--compare {spec!r}: unknown key {key!r}; keys: {', '.join(SPEC_KEYS)}"
                )
            kv[key] = value.strip()
    elif spec.endswith(".toml"):
        kv["task_file"] = spec
    else:
        name, _, m = spec.partition(":")
        kv["vlm"] = name
        if m:
            kv["model"] = m
    vtask = get_task("", Path(kv["task_file"])) if "task_file" in kv else task
    try:
        rate = float(kv["rate"]) if "rate" in kv else None
        side = int(kv["max_image_side"]) if "max_image_side" in kv else None
        fpr, fnr = float(kv.get("stub_fpr", 0)), float(kv.get("stub_fnr", 0))
        seed = int(kv.get("seed", 0))
    except ValueError as e:
        raise BppError(f"--compare {spec!r}: {e}") from None
    if rate is not None and rate <= 0:
        raise BppError(f"--compare {spec!r}: rate must be positive")
    for key, allowed in (("media_resolution", MEDIA_RESOLUTIONS), ("reasoning_effort", EFFORTS)):
        if key in kv and kv[key] not in allowed:
            raise BppError(f"--compare {spec!r}: {key} must be one of {', '.join(allowed)}")
    return Variant(
        label=kv.get("label", spec),
        task=vtask,
        vlm=kv.get("vlm", vlm),
        model=kv.get("model", model if "vlm" not in kv else ""),
        base_url=kv.get("base_url", base_url),
        rate_hz=rate,
        stub_fpr=fpr,
        stub_fnr=fnr,
        seed=seed,
        max_image_side=side,
        media_resolution=kv.get("media_resolution"),
        reasoning_effort=kv.get("reasoning_effort"),
    )


# ---------------------------------------------------------------- references


def reviewed_reference(path: Path, keep_phi: bool) -> tuple[scoring.Reference, sc.Sidecar]:
    """The reviewed keyframes of the sidecar at `path` (`scoring.load_reviewed_reference`)."""
    return scoring.load_reviewed_reference(path, keep_phi)


def detection_of(path: Path, task: Task) -> scoring.Detection:
    """The detector's keyframes in a sidecar: the rising edges of its answers."""
    try:
        side = sc.load(path)
    except BppError as e:
        raise ScoreError(
            f"{e}; label the episode first (bpp-label ... --task {task.name})"
        ) from None
    return scoring.detection_from_answers(
        [q.t_ns for q in side.queries], [q.answer for q in side.queries], task.max_keyframes
    )


# ---------------------------------------------------------------- variants


def run_variant(
    variant: Variant,
    items: Sequence[tuple[Path, Path]],
    out_dir: Path,
    cache_path: Path | None,
    concurrency: int,
    usage: VariantUsage | None = None,
) -> dict[Path, str]:
    """Label `items` with `variant` into `out_dir` (a `labeler.run` run). Returns episode ->
    error message for the episodes it could not label completely; fills `usage` when given.

    Raises `RunStopped` when the run could not go on (bad credentials), `BppError`,
    `KeyError` or `ValueError` when the variant's backend cannot be built.
    """
    settings = BackendConfig(
        model=variant.model,
        base_url=variant.base_url,
        stub_fpr=variant.stub_fpr,
        stub_fnr=variant.stub_fnr,
        seed=variant.seed,
        max_image_side=variant.max_image_side,
        media_resolution=variant.media_resolution,
        reasoning_effort=variant.reasoning_effort,
    )
    from labeler.run import BAD, RunPlan, run  # the engine and its readers: not for --help

    backend_cfg = configured(variant.vlm, settings, variant.task)
    backend = make_backend(variant.vlm, backend_cfg)
    cfg = LabelConfig(
        task=variant.task,
        rate_hz=variant.rate_hz or variant.task.rate_hz,
        concurrency=concurrency,
        out_dir=out_dir,
        max_image_side=variant.max_image_side,
        seed=variant.seed,
    )
    cache = cache_path if backend.cacheable else None
    plan = RunPlan(cfg, variant.vlm, backend_cfg, backend, cache_path=cache, quiet=True)
    ex = (outcome := run(plan, list(items))).executed
    if ex.interrupted is not None:  # the signal goes on to the handler outside the run
        signal.raise_signal(ex.interrupted)
    if ex.fatal is not None:
        raise RunStopped(ex.fatal)
    if usage is not None:
        usage.queries = sum(r.queries for r in ex.results)
        usage.images = sum(r.images for r in ex.results)
        usage.billed = outcome.usage
        usage.model = backend.model
    return {r.path: r.message or r.status for r in ex.results if r.status in BAD}


# ---------------------------------------------------------------- main


@flag_set
class ScoreFlags:
    """What `bpp-label score` was told."""

    #: episodes or folders
    paths: tuple[Path, ...] = flag((), positional=True, nargs="+", metavar="PATH")
    #: task name (or the name in --task-file); required
    task: str = flag("")
    #: custom task as TOML ([task] table); default: none
    task_file: Path | None = flag(None, metavar="FILE")
    #: reference: human-reviewed sidecars (default) or sim ground truth
    against: Literal["reviewed", "ground-truth"] = flag("reviewed")
    #: edge tolerance, s (default 1)
    tau: float = flag(1.0, metavar="S", ge=0)
    #: where the sidecars live, as bpp-label --out wrote them (default: beside the episodes)
    out: Path | None = flag(None, metavar="DIR")
    #: also write the scores as JSON
    json: Path | None = flag(None, metavar="FILE")
    #: label and score a variant: TASK.toml, BACKEND[:MODEL] or key=value,... (repeatable;
    #: one row each)
    compare: tuple[str, ...] = flag((), metavar="SPEC")
    #: backend of --compare task files (default stub)
    vlm: str = flag("stub")
    #: model of --compare task files (default: the backend's)
    model: str = shared(BackendFlags, "model")
    #: server URL of --compare task files (default: the provider's)
    base_url: str | None = shared(BackendFlags, "base_url")
    #: response cache (default: bpp-label's, {cache})
    cache: Path | None = flag(None, metavar="PATH")
    #: do not use the response cache
    no_cache: bool = flag(False)
    #: --compare requests in flight at once (default 8)
    concurrency: int = flag(8, metavar="N")
    #: keep --compare sidecars under DIR/<variant #>
    keep: Path | None = flag(None, metavar="DIR")
    #: --compare cost: USD per million input tokens (default: the built-in table)
    price_in: float | None = flag(None, metavar="USD")
    #: --compare cost: USD per million output (and thinking) tokens (default: the built-in
    #: table)
    price_out: float | None = flag(None, metavar="USD")


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        PROG,
        "Score detector keyframes against reviewed labels or sim ground truth "
        "(edge precision/recall/F1 within ±tau, mean onset offset, per-query agreement).",
        version=False,
    )
    add_flags(p, ScoreFlags, fill={"cache": str(default_cache_path())})
    return p


def main(argv: Sequence[str] | None = None) -> int:
    f, problem = parse_command(build_parser(), ScoreFlags, argv)
    if not f.task and not f.task_file:
        return usage_error(PROG, "--task is required (or --task-file)")
    if problem is not None:
        return usage_error(PROG, problem)
    try:
        task = get_task(f.task, f.task_file)
        variants = [parse_spec(s, task, f.vlm, f.model, f.base_url) for s in f.compare]
    except BppError as e:
        return usage_error(PROG, str(e))
    from data_schemas.readers import discover_items

    found = discover_items(f.paths)
    for msg in found.problems:
        print(f"error: {printable(msg)}", file=sys.stderr)
    if not found.episodes:
        print("bpp-label score: no episodes found", file=sys.stderr)
        return 1
    refs, skipped = _references(list(found.episodes), task, f, keep_phi=bool(variants))
    scored = [(ep, root) for ep, root in found.episodes if ep in refs]
    for msg in skipped.values():
        print(f"skipped: {msg}", file=sys.stderr)
    if not scored:
        print("bpp-label score: no episode has a reference to score against", file=sys.stderr)
        return 1
    report: dict[str, Any] = {
        "task": task.name,
        "against": f.against,
        "tau_s": f.tau,
        "skipped": skipped,
        "variants": [],
    }
    if variants:
        failed = _score_variants(variants, scored, refs, f, report["variants"])
    else:
        failed = _score_sidecars(task, scored, refs, f, report["variants"])
    for v in report["variants"]:
        for msg in v["errors"].values():
            print(f"error: {msg}", file=sys.stderr)
    print(f"{len(scored)} episodes against {f.against} (tau {f.tau:g} s); {len(skipped)} skipped")
    if f.json is not None:
        sc.atomic_write(f.json, (json.dumps(report, indent=1) + "\n").encode())
    return 1 if failed else 0


def _references(
    items: list[tuple[Path, Path]], task: Task, f: ScoreFlags, keep_phi: bool
) -> tuple[dict[Path, scoring.Reference], dict[str, str]]:
    """The reference of each episode, once (shared by every variant), and why the others
    have none (episode -> message)."""
    refs: dict[Path, scoring.Reference] = {}
    skipped: dict[str, str] = {}
    for ep, root in items:
        try:
            if f.against == "reviewed":
                refs[ep], _ = reviewed_reference(
                    sc.sidecar_path(ep, task.name, f.out, root), keep_phi=keep_phi
                )
            else:
                refs[ep] = ground_truth_of(ep, task)
        except BppError as e:
            skipped[str(ep)] = str(e)
    return refs, skipped


def _score_sidecars(
    task: Task,
    scored: list[tuple[Path, Path]],
    refs: dict[Path, scoring.Reference],
    f: ScoreFlags,
    out: list[dict[str, Any]],
) -> bool:
    """Score the sidecars at PATH (or under --out): one row per episode. Appends the JSON
    entry to `out`; returns whether some episode could not be scored."""
    per = score_episodes(
        scored, refs, lambda ep, root: sc.sidecar_path(ep, task.name, f.out, root), task, f.tau
    )
    out.append(_variant_json("sidecars", None, per))
    rows = [(_rel(ep, root), scoring.score(c)) for (ep, root), c in per.counts.items()]
    rows.append(("overall", scoring.overall(list(per.counts.values()))))
    print(scoring.table(rows))
    return bool(per.errors)


def _score_variants(
    variants: list[Variant],
    scored: list[tuple[Path, Path]],
    refs: dict[Path, scoring.Reference],
    f: ScoreFlags,
    out: list[dict[str, Any]],
) -> bool:
    """Label each variant into a temporary folder (or under --keep) and score it: one row
    per variant, with its cost. Appends the JSON entries to `out`; returns whether a variant
    failed on some episode."""
    cache_path = None if f.no_cache else f.cache or default_cache_path()
    rows = []
    costs: dict[str, list[str]] = {"est_cost": [], "billed": []}
    failed = False
    with tempfile.TemporaryDirectory(prefix="bpp-score-") as tmp:
        base = f.keep or Path(tmp)
        for k, v in enumerate(variants):
            out_dir = base / f"variant_{k}"
            usage = VariantUsage()
            try:
                errors = run_variant(v, scored, out_dir, cache_path, f.concurrency, usage)
            except (BppError, KeyError, ValueError) as e:
                print(f"error: --compare {v.label}: {str(e).strip(chr(39))}", file=sys.stderr)
                failed = True
                continue
            per = score_episodes(
                scored,
                refs,
                lambda ep, root, v=v, out_dir=out_dir: sc.sidecar_path(
                    ep, v.task.name, out_dir, root
                ),
                v.task,
                f.tau,
            )
            for ep, msg in errors.items():
                per.errors.setdefault(str(ep), msg)
            failed = failed or bool(per.errors)
            est, billed = usage.cost_cells(v, f.price_in, f.price_out)
            out.append({**_variant_json(v.label, v, per), "cost": usage.cost_json(est, billed)})
            rows.append((v.label, scoring.overall(list(per.counts.values()))))
            costs["est_cost"].append(est)
            costs["billed"].append(billed)
    print(scoring.table(rows, first="variant", extra=costs))
    return failed


@dataclass
class EpisodeScores:
    counts: dict[tuple[Path, Path], scoring.Counts]
    errors: dict[str, str]


def score_episodes(
    items: Sequence[tuple[Path, Path]],
    refs: dict[Path, scoring.Reference],
    sidecar_of: Any,
    task: Task,
    tau_s: float,
) -> EpisodeScores:
    """Counts per episode for the detector sidecars at `sidecar_of(episode, root)`."""
    out = EpisodeScores({}, {})
    for ep, root in items:
        try:
            det = detection_of(sidecar_of(ep, root), task)
        except ScoreError as e:
            out.errors[str(ep)] = str(e)
            continue
        out.counts[(ep, root)] = scoring.episode_counts(det, refs[ep], tau_s)
    return out


def _rel(ep: Path, root: Path) -> str:
    try:
        return str(ep.relative_to(root)) or ep.name
    except ValueError:
        return str(ep)


def _variant_json(label: str, v: Variant | None, per: EpisodeScores) -> dict[str, Any]:
    spec = None
    if v is not None:
        spec = {
            "task": v.task.name,
            "prompt_sha256": v.task.prompt_sha256,
            "vlm": v.vlm,
            "model": v.model,
            "rate_hz": v.rate_hz or v.task.rate_hz,
            "media_resolution": v.media_resolution,
            "reasoning_effort": v.reasoning_effort,
        }
    return {
        "label": label,
        "spec": spec,
        "overall": scoring.overall(list(per.counts.values())).to_json(),
        "episodes": [
            {"episode": str(ep), **scoring.score(c).to_json()} for (ep, _), c in per.counts.items()
        ],
        "errors": per.errors,
    }
