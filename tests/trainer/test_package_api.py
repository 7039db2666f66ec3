"""The trainer package's public names (`from trainer import Runtime, load_policy, ...`):
each resolves to its wing's definition, and importing the package loads no torch."""

from __future__ import annotations

import subprocess
import sys

import trainer


def test_every_public_name_resolves_to_its_definition() -> None:
    for name in trainer.__all__:
        obj = getattr(trainer, name)
        assert obj.__name__ == name and obj.__module__.startswith("trainer.")


def test_importing_the_package_loads_no_torch() -> None:
    code = "import sys, trainer; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
