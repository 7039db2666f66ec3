"""Shared helpers for the sim tests: run an expert episode and sample signals like the labeler."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import sim
from sim.env import Observation, recording_horizon_s

#: Query rate of each sim task, Hz (its labeling task's).
QUERY_HZ = {name: spec.task.rate_hz for name, spec in sim.TASKS.items()}


@dataclass
class Run:
    observations: list[Observation]
    actions: list[np.ndarray]
    success: bool
    score: float
    task_state: object


def run_expert(
    task: str, seed: int, image_size: int = 32, style: str = "steady", render: bool = True
) -> Run:
    """The expert's episode `seed` of `task` in operator `style`; `render=False` is physics
    only (observations then hold no images)."""
    horizon = recording_horizon_s(task, [style])
    env = sim.make_env(task, seed=seed, image_size=image_size, render=render, horizon_s=horizon)
    obs = env.reset()
    policy = env.expert(style)
    observations, actions = [obs], []
    while not env.done:
        a = policy(obs)
        actions.append(a)
        obs = env.step(a)
        observations.append(obs)
    out = Run(observations, actions, env.success, env.score, env.task_state)
    env.close()
    return out


def sampled_onsets(
    times_ns: list[int], values: list[bool], start_ns: int, rate_hz: float
) -> list[int]:
    """Rising edges seen when sampling `values` (a step signal recorded at `times_ns`) at
    `rate_hz` from `start_ns`: the answer at t is the newest record at or before t, and the
    answer before the first query counts as NO. Returns the query times of the edges, ns."""
    t_arr = np.asarray(times_ns)
    edges: list[int] = []
    prev, k = False, 0
    while True:
        t = start_ns + round(k * 1e9 / rate_hz)
        if t > t_arr[-1]:
            return edges
        i = int(np.searchsorted(t_arr, t, side="right")) - 1
        now = bool(values[i]) if i >= 0 else False
        if now and not prev:
            edges.append(t)
        prev, k = now, k + 1


def raw_onsets(values: list[bool]) -> int:
    v = np.asarray(values, bool)
    return int(v[0]) + int(np.sum(v[1:] & ~v[:-1]))
