"""Trainer test fixtures: a session-wide labeled dataset (written by tests/trainer/factory.py,
where the episode writers and the tiny model flags live)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.trainer.factory import make_dataset_dir

# pytest -n 2 on two cores: one torch thread per worker avoids oversubscription stalls.
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset_dir(tmp_path_factory.mktemp("trainer_data"))
