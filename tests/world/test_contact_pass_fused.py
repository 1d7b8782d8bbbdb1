"""The constrained contact loop's pass in one launch (``collision._FUSED_PASS``: reach, broad
phase, margins and contact rounds in ``contact_pass_kernel``) gives exactly what the separate
kernels and their numpy glue give: positions, fractions, contact counts and slide parts."""

import numpy as np
import pytest

import formation_env
from formation_env.world import collision

# constrained teams (the loop re-projects their groups); corridor's free robots for the slides
SCENARIOS = ["paper_circle", "towing_chain", "rigid_transport", "unicycle_line", "moving_goal"]


def _compare(w, args, free, monkeypatch):
    monkeypatch.setattr(collision, "_FUSED_PASS", True)
    a = w.resolve(*args, free=free)
    monkeypatch.setattr(collision, "_FUSED_PASS", False)
    b = w.resolve(*args, free=free)
    for k in a.__dataclass_fields__:
        x, y = getattr(a, k), getattr(b, k)
        assert (x is None) == (y is None), k
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=k)
    return a


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_fused_pass_equals_the_separate_kernels(scenario, monkeypatch):
    """Robots pushed toward each other over a 64-row batch (the parallel build) and one row
    (the serial one): pairs meet, groups stop and are re-projected."""
    cfg = formation_env.load_config(scenario)
    for b in (64, 1):
        venv = formation_env.make_vec_env(cfg, b, seed=3)
        venv.reset()
        core, law = venv.core, venv.core_state.law
        w = core.world
        rng = np.random.default_rng(5)
        met = 0
        for _ in range(12):
            centre = law.pos.mean(axis=1, keepdims=True)
            # each robot toward the team's centre and a little beyond, plus noise: pairs meet
            new = law.pos + 1.2 * (centre - law.pos) + rng.normal(0.0, 0.05, law.pos.shape)
            args = (law.pos, new, law.t, law.t + 0.05, core.model.groups, core.model.project)
            res = _compare(w, args, core._free_robots, monkeypatch)
            met += int(np.count_nonzero(res.contacts))
        assert met > 0  # the contact loop ran and robots met


def test_fused_pass_keeps_slide_parts_across_passes(monkeypatch):
    """A free robot sliding along a wall beside a constrained pair: the slide's part survives
    the later passes of the loop (as the glue's copy where ≥ 0 keeps it)."""
    from formation_env.world import World
    from formation_env.world.shapes import SegmentObstacle

    w = World([SegmentObstacle([-1.0, -0.2], [5.0, -0.2], thickness=0.0)], [0.1] * 3, 1)
    old = np.array([[[0.0, 0.0], [0.6, 0.0], [0.3, 0.3]]])
    new = np.array([[[0.5, -0.3], [0.1, 0.0], [0.3, -0.4]]])

    class Same:
        def __init__(self, pos):
            self.pos = pos

    free = np.array([False, False, True])
    res = _compare(w, (old, new, 0.0, 0.05, [0, 0, 1], Same), free, monkeypatch)
    assert res.collided.any() or np.any(res.contacts)
