"""trainer/policy/observation.py: the record every `act` takes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trainer.policy.observation import Observation


def test_an_observation_needs_only_frames_and_proprio_and_is_frozen():
    obs = Observation({"/cam": np.zeros((4, 4, 3), np.uint8)}, [0.0, 1.0])
    assert (obs.task_vector, tuple(obs.keyframe_images), obs.oracle, obs.t_s) == (
        None,
        (),
        None,
        None,
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        obs.t_s = 1.0  # type: ignore[misc]
    later = dataclasses.replace(obs, t_s=1.0, oracle=[0, 1])
    assert (later.t_s, obs.t_s) == (1.0, None) and later.images is obs.images
