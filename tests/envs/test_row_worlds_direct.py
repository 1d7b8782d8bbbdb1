"""Procedural layouts: RowWorlds' direct per-row kernel launches equal the rows' World answers.

``RowWorlds`` answers ``geometry``, ``clearance``, ``lidar`` and ``resolve`` by launching each
row's serial kernel itself (static rows, fast backend, kernels on) instead of calling the row's
``World`` method, and ``resolve`` hands a row to its ``World.resolve`` whenever the quick kernel
finds that someone stopped or may meet another robot. Both ways must give the same bits, query
by query and over whole rollouts.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest

import formation_env
from formation_env import _jit
from formation_env.envs.row_worlds import RowWorlds

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")


def _generic(monkeypatch):
    monkeypatch.setattr(RowWorlds, "_direct", lambda self, backend: False)


_FIELDS = ("distance", "normal", "rho", "mask", "pos", "collided", "fraction", "obstacle", "pushed", "crushed",
           "contacts")  # fmt: skip


def _assert_as_the_rows_worlds(monkeypatch, name, got, call):
    """``got`` (``call()`` on the direct path) equals ``call()`` through the rows' World methods."""
    with monkeypatch.context() as m:
        _generic(m)
        want = call()
    if isinstance(got, np.ndarray):
        np.testing.assert_array_equal(got, want, err_msg=name)
        return
    for f in _FIELDS:
        if hasattr(want, f):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f"{name}.{f}")


def _rollout(steps: int, b: int, seed: int, overrides=None):
    venv = formation_env.make_vec_env("procedural_traps", b, seed=seed, overrides=overrides)
    out = [venv.reset()]
    rng = np.random.default_rng(3)
    for _ in range(steps):
        # large actions (speed up to σ_max) so that robots reach the trap walls and stop
        acts = rng.uniform(-1, 1, (venv.num_envs, venv.action_space.shape[0])).astype(np.float32)
        obs, rew, done, _ = venv.step(acts)
        out += [obs, rew, done, venv.core_state.law.pos.copy(), venv.last_output.collisions.copy()]
    return out


# velocity actions drive robots into walls and each other (the law's λ actions keep clear)
CASES = [{"control.mode": "velocity"}, {"control.mode": "velocity", "observation.lidar.include_robots": True}]


@pytest.mark.parametrize("overrides", CASES, ids=["velocity", "velocity+robots"])
def test_direct_rollouts_equal_the_rows_worlds(monkeypatch, overrides):
    from formation_env.world import World, _stacked, collision

    handed, met = [], []

    def counted(fn, log):
        def run(*a, **k):
            log.append(1)
            return fn(*a, **k)

        return run

    def rows_counted(pair):
        def run(*a, **k):
            met.extend(a[6].tolist())  # the batch rows the pass takes
            return pair[0](*a, **k)

        return (run, run)

    with monkeypatch.context() as m:
        m.setattr(World, "resolve", counted(World.resolve, handed))
        m.setattr(collision, "_robots_only", counted(collision._robots_only, met))
        m.setattr(_stacked, "rows_solid_pass_kernel", rows_counted(_stacked.rows_solid_pass_kernel))
        fast = _rollout(120, 6, 11, overrides)
    with monkeypatch.context() as m:
        _generic(m)
        slow = _rollout(120, 6, 11, overrides)
    assert len(fast) == len(slow)
    for a, c in zip(fast, slow):
        np.testing.assert_array_equal(a, c)
    hits = sum(int(np.sum(x)) for x in fast[5::5])
    assert hits > 0, "no collision in the rollout: resolve's fallback path went untested"
    # most rows take the quick kernel; rows where robots may meet go on to rule 3 alone, all in
    # one launch of the solid pass (rows where someone stopped, to World.resolve:
    # test_each_query_equals_the_rows_worlds)
    assert 0 < len(met) < 120 * 6 / 2, len(met)
    assert len(handed) <= len(met), (len(handed), len(met))


def test_each_query_equals_the_rows_worlds(monkeypatch):
    from formation_env.world import World

    handed = []
    resolve = World.resolve

    def counted(self, *a, **k):
        handed.append(1)
        return resolve(self, *a, **k)

    monkeypatch.setattr(World, "resolve", counted)
    venv = formation_env.make_vec_env("procedural_traps", 5, seed=4)
    venv.reset()
    core = venv.core
    world = core.world
    assert isinstance(world, RowWorlds)
    rng = np.random.default_rng(5)
    stops = []
    for _ in range(25):
        venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))
        law = venv.core_state.law
        pos, heading, t = law.pos, law.heading, law.t
        # displacements long enough to reach the layout's obstacles (metres away at the start)
        new = pos + rng.normal(scale=3.0, size=pos.shape)
        groups = core.model.groups
        calls = {
            "geometry": partial(world.geometry, pos, t, 0.8, check=False),
            "clearance": partial(world.clearance, pos, t, check=False),
            "lidar": partial(world.lidar, pos, heading, t, 16, 5.0),
            "lidar fov": partial(world.lidar, pos, heading, t, 7, 3.0, fov=np.pi / 2, include_robots=True),
            "resolve": partial(world.resolve, pos, new, t, t, groups, core.model.project, check=False),
        }
        for name, call in calls.items():
            before = len(handed)
            got = call()
            if name == "resolve":  # rows the direct path handed to their World.resolve
                stops.append(len(handed) - before)
            _assert_as_the_rows_worlds(monkeypatch, name, got, call)
    assert sum(stops) > 0, "no row stopped: the direct resolve's World.resolve fallback went untested"


def test_direct_lidar_names_bad_input():
    venv = formation_env.make_vec_env("procedural_traps", 2, seed=0)
    venv.reset()
    law = venv.core_state.law
    with pytest.raises(formation_env.errors.ShapeError, match="num_rays"):
        venv.core.world.lidar(law.pos, law.heading, law.t, 0, 5.0)
    with pytest.raises(formation_env.errors.FormationError, match="heading"):
        venv.core.world.lidar(law.pos, law.heading[:, :1], law.t, 4, 5.0)


def test_a_row_that_outgrows_the_stack_is_restacked(monkeypatch):
    """set_row with more parts, more polygon vertices and more elements than any row had
    restacks every row; each query then still gives the rows' World answers, and a row given
    back a small layout leaves no trace of the big one; a row without obstacles is answered as
    its World answers it."""
    from formation_env.world import CircleObstacle, PolygonObstacle

    venv = formation_env.make_vec_env("procedural_traps", 4, seed=2)
    venv.reset()
    world = venv.core.world
    law = venv.core_state.law
    pos, heading, t = law.pos, law.heading, law.t
    world.clearance(pos, t, check=False)  # builds the stack
    stack = world._stack
    stride, vertices = stack.stride, stack.vertices
    base = venv.core.procedural.base
    near = pos[2].mean(axis=0)
    octagon = near + 0.9 * np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], 1)
    big = tuple(base) + tuple(
        CircleObstacle(near + [1.0 + 0.4 * k, 0.2 * k], 0.1) for k in range(stride)
    ) + (PolygonObstacle(octagon + [0.0, 1.5]),)
    small = world.row(1).obstacles
    rng = np.random.default_rng(0)
    for b, specs in ((2, big), (2, small), (0, big), (3, ())):  # (3: no obstacle at all)
        world.set_row(b, specs)
        new = pos + rng.normal(scale=1.5, size=pos.shape)
        calls = {
            "geometry": partial(world.geometry, pos, t, 1.5, check=False),
            "clearance": partial(world.clearance, pos, t, check=False),
            "lidar": partial(world.lidar, pos, heading, t, 16, 5.0),
            "resolve": partial(world.resolve, pos, new, t, t, venv.core.model.groups, None, check=False),
        }
        for name, call in calls.items():
            _assert_as_the_rows_worlds(monkeypatch, name, call(), call)
    assert world._stack is stack and stack.stride > stride and stack.vertices > vertices
    assert stack.count[2] == world.row(2).num_parts < stack.count[0] and stack.count[3] == 0
