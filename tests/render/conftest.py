"""Helpers for the rendering tests: rollouts of known states, pixel sampling."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import formation_env
from formation_env.envs.core import CoreState


def rollout(
    name: str, steps: int, *, seed: int = 0, **env_kwargs
) -> tuple[object, list[tuple[CoreState, dict]]]:
    """A parallel env of ``name`` after ``steps`` pure-law steps, and the (state, last) after each."""
    env = formation_env.parallel_env(name, **env_kwargs)
    env.reset(seed=seed)
    zero = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.possible_agents}
    states = [(env.core_state, {})]
    for _ in range(steps):
        if not env.agents:
            break
        env.step({a: zero[a] for a in env.agents})
        states.append((env.core_state, dict(env._last)))
    return env, states


def with_positions(
    state: CoreState, pos: np.ndarray, heading: np.ndarray | None = None, t: float | None = None
) -> CoreState:
    """``state`` (B = 1) with robots moved to ``pos`` (N, 2) [m] (and heading (N,), time t)."""
    law = state.law
    new_law = replace(
        law,
        pos=np.asarray(pos, dtype=np.float64)[None],
        heading=law.heading if heading is None else np.asarray(heading, dtype=np.float64)[None],
        t=law.t if t is None else np.array([float(t)]),
    )
    return replace(state, law=new_law)


def pixel(frame: np.ndarray, px: np.ndarray) -> tuple[int, int, int]:
    """Colour of the pixel containing continuous pixel coordinates ``px`` (col, row)."""
    c, r = int(np.floor(px[0])), int(np.floor(px[1]))
    return tuple(int(v) for v in frame[r, c])


@pytest.fixture
def headless_human(monkeypatch):
    """render_mode='human' on SDL's dummy driver, chosen as a user would (the window code path runs)."""
    from formation_env.render import _backend

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setattr(_backend, "_DRIVER_SET_HERE", False)
