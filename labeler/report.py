"""The end-of-run summary table (plain text, fixed-width)."""

from __future__ import annotations

import sys
import unicodedata
from collections.abc import Sequence
from pathlib import Path

from data_schemas.placement import display_name
from data_schemas.text_table import text_table
from labeler.records import EpisodeResult


def printable(text: str) -> str:
    """`text` safe to print on one terminal line: control characters (ANSI escapes,
    newlines) and bytes that are not UTF-8 (file names decoded with surrogateescape) are
    shown as escapes, so a file name can neither break the table nor drive the terminal."""
    out = []
    for ch in text:
        o = ord(ch)
        if 0xDC80 <= o <= 0xDCFF:  # an undecodable byte of a file name
            out.append(f"\\x{o - 0xDC00:02x}")
        elif unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Zl", "Zp"):
            out.append(ch.encode("unicode_escape").decode("ascii"))
        else:
            out.append(ch)
    return "".join(out)


def _name(p: Path, roots: Sequence[Path]) -> str:
    """The episode's path as mirrored under --out (`day1/ep_0.hdf5`), taken from the most
    specific root it lies in (`data_schemas.placement`)."""
    inside = [r for r in roots if p == r or p.is_relative_to(r)]
    if not inside:
        return printable(str(p))
    return printable(display_name(p, max(inside, key=lambda r: len(r.parts))))


def summary(
    results: Sequence[EpisodeResult],
    wall_s: float,
    roots: Sequence[Path],
    dry_run: bool = False,
    requests: int = 0,
    retries: int = 0,
) -> str:
    """Per-episode rows and run totals: episodes labeled/skipped/failed, queries new/cached/
    unknown, keyframes, tokens, wall time and queries per second."""
    if dry_run:
        rows = [
            (_name(r.path, roots), r.queries, r.cached, r.images, r.est_tokens)
            for r in results
            if r.queries
        ]
        tq = sum(r.queries for r in results)
        tc = sum(r.cached for r in results)
        out = (
            [text_table(("episode", "queries", "cached", "images", "est. tokens"), rows)]
            if rows
            else []
        )
        out.append(
            f"dry run: {tq} queries ({tq - tc} to send, {tc} cached), "
            f"{sum(r.images for r in results)} images, ~{sum(r.est_tokens for r in results)} "
            f"tokens; {sum(r.status == 'skipped' and not r.queries for r in results)} "
            "episodes up to date; nothing sent"
        )
        return "\n".join(out)
    table_rows: list[tuple[object, ...]] = [
        (_name(r.path, roots), r.status, r.queries, r.new, r.cached, r.unknown, r.keyframes)
        for r in results
    ]
    done = [r for r in results if r.status in ("labeled", "incomplete")]
    n_q = sum(r.queries for r in done)
    by = {
        s: sum(r.status == s for r in results)
        for s in ("labeled", "incomplete", "skipped", "failed", "conflict")
    }
    kf = [r.keyframes for r in done]
    lines = [
        text_table(
            ("episode", "status", "queries", "new", "cached", "unknown", "keyframes"), table_rows
        ),
        "",
        f"episodes: {by['labeled']} labeled, {by['incomplete']} incomplete, "
        f"{by['skipped']} skipped, {by['failed']} failed, {by['conflict']} conflicts",
        f"queries:  {sum(r.new for r in done)} new, {sum(r.cached for r in done)} cached, "
        f"{sum(r.unknown for r in done)} unknown  ({requests} requests, {retries} retries)",
        f"keyframes per episode: {sum(kf) / len(kf):.2f} (min {min(kf)}, max {max(kf)})"
        if kf
        else "keyframes per episode: -",
        f"tokens: {sum(r.tokens for r in done)}   wall: {wall_s:.2f} s   "
        f"{n_q / wall_s if wall_s > 0 else 0:.1f} queries/s",
    ]
    replaced = [r for r in results if r.replaced_review]
    if replaced:
        lines.append(
            f"reviews replaced: {len(replaced)} human-reviewed sidecars relabeled by --force; "
            "each old file is kept beside it (*.rev<N>.bak) and its keyframes are listed in "
            "review.history (op relabel_dropped)"
        )
    return "\n".join(lines)


def usage_error(prog: str, msg: str) -> int:
    """Print `msg` as `prog`'s usage error (one line on stderr); returns the exit status 2."""
    print(f"{prog}: error: {printable(msg)}", file=sys.stderr)
    return 2
