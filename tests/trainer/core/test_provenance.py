"""The code digest that decides whether a saved run or evaluation still matches the code
(trainer/core/provenance.py)."""

from __future__ import annotations

import hashlib
from pathlib import Path

from trainer.core import provenance


def test_the_digest_reads_every_package_of_this_checkout() -> None:
    root = provenance.ROOT
    for pkg in provenance.PACKAGES:
        assert (root / pkg / "__init__.py").is_file(), pkg
    assert (root / "trainer" / "core" / "provenance.py").is_file()
    # A digest over no files is sha256 of nothing: the sign of a root that holds no package.
    assert provenance.source_digest() != hashlib.sha256().hexdigest()


def test_the_digest_follows_a_source_edit_and_ignores_other_files(tmp_path: Path) -> None:
    for pkg in provenance.PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text(f'"""{pkg}"""\n')
    before = provenance.source_digest(tmp_path)
    (tmp_path / "trainer" / "notes.md").write_text("not code\n")
    assert provenance.source_digest(tmp_path) == before
    (tmp_path / "sim" / "__init__.py").write_text('"""sim, edited"""\n')
    assert provenance.source_digest(tmp_path) != before
