"""The fixed-width text table every command prints (run summaries, scores, cost estimates).

It lives in data_schemas, the lowest layer, so every package and the benchmarks can print
the same table.
"""

from __future__ import annotations

from collections.abc import Sequence


def text_table(header: Sequence[object], rows: Sequence[Sequence[object]], left: int = 1) -> str:
    """`header`, a rule of dashes, then `rows`, each cell as `str`, columns two spaces apart
    and as wide as their widest cell. The first `left` columns are left-aligned (names), the
    others right-aligned (numbers). Every row must have as many cells as `header`."""
    cells = [[str(c) for c in header], *[[str(c) for c in r] for r in rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = [
        "  ".join(
            c.ljust(w) if i < left else c.rjust(w)
            for i, (c, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in cells
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
