"""The fused single-launch collision step for serial batches (``collision._QUICK``: rule 1 and
the robots' broad phase in one kernel) gives exactly what the two-kernel path gives."""

import numpy as np
import pytest

import formation_env
from formation_env.world import collision

SCENARIOS = ["paper_circle", "towing_chain", "corridor", "moving_goal", "u_trap"]


def _start(scenario: str, seed: int):
    """(env core, its law state after reset, its world)."""
    env = formation_env.parallel_env(scenario)
    env.reset(seed=seed)
    return env.core, env.core_state.law, env.core.world


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("step", [0.001, 0.05, 0.4])
def test_quick_path_equals_the_two_kernel_path(scenario, step, monkeypatch):
    core, law, w = _start(scenario, 3)
    rng = np.random.default_rng(7)
    outcomes = set()
    for _ in range(40):
        new = law.pos + rng.normal(0.0, step, law.pos.shape)
        args = (law.pos, new, law.t, law.t + 0.05, core.model.groups, core.model.project)
        monkeypatch.setattr(collision, "_QUICK", True)
        a = w.resolve(*args, free=core._free_robots)
        monkeypatch.setattr(collision, "_QUICK", False)
        b = w.resolve(*args, free=core._free_robots)
        for k in a.__dataclass_fields__:
            x, y = getattr(a, k), getattr(b, k)
            assert (x is None) == (y is None), k
            if x is not None:
                np.testing.assert_array_equal(x, y, err_msg=k)
        outcomes.add((bool(a.collided.any()), bool(np.any(a.contacts))))
    if step == 0.4:  # big steps hit obstacles or other robots: the slow branches were taken too
        assert any(c or r for c, r in outcomes)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_clearance_on_the_way_equals_world_clearance(scenario):
    """``resolve(..., clearance=True)``: where the quick step computed the end clearance it is
    ``World.clearance`` of the result at t_new, bit for bit; where robots stopped or met it is
    left to the caller (``None``), and a free run of small steps does compute it."""
    core, law, w = _start(scenario, 4)
    rng = np.random.default_rng(8)
    seen = {True: 0, False: 0}
    for step in [0.001] * 10 + [0.4] * 30:
        new = law.pos + rng.normal(0.0, step, law.pos.shape)
        res = w.resolve(law.pos, new, law.t, law.t + 0.05, core.model.groups, core.model.project,
                        free=core._free_robots, clearance=True)  # fmt: skip
        plain = w.resolve(law.pos, new, law.t, law.t + 0.05, core.model.groups, core.model.project,
                          free=core._free_robots)  # fmt: skip
        assert plain.clearance is None
        np.testing.assert_array_equal(res.pos, plain.pos)
        seen[res.clearance is not None] += 1
        if res.clearance is not None:
            assert not res.collided.any() and not np.any(res.contacts)
            np.testing.assert_array_equal(res.clearance, w.clearance(res.pos, law.t + 0.05))
    assert seen[True] >= 10


def test_group_label_cache_tells_byte_orders_apart():
    # the cache is keyed by the array's type and bytes: the same bytes read big-endian are other labels
    from formation_env.world.collision import _group_labels

    little = np.array([256, 1, 0], dtype="<i8")
    big = little.view(">i8")  # values 2⁴⁸, 2⁵⁶, 0
    assert _group_labels(little, 3).tolist() == [2, 1, 0]
    assert _group_labels(big, 3).tolist() == [1, 2, 0]
    assert _group_labels(little, 3).tolist() == [2, 1, 0]
