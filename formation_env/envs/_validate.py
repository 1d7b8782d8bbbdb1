"""Checks at env construction that need the law's projection or the world's geometry.

Loading a config checks fields and cross-field rules (:mod:`formation_env.config`); these
run once the scenario and the world exist, before the first reset:

* the nominal spawn must lie near every holonomic constraint: the start projection corrects
  small offsets (rounding, jitter), not a robot 20 m off its circle;
* the places a fixed goal sends robots to (goal + slot, or the formation around a centroid
  goal) must be clear of static obstacles and inside an arena, or the team presses against
  the obstacle forever.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.config import ScenarioConfig, WallsObs
from formation_env.errors import ConfigError

__all__ = ["SPAWN_PROJECTION_TOL", "check_goal_clear", "check_spawn_near_constraints"]

#: [m] the start projection may move a robot of the nominal spawn this far (or two robot
#: radii, if more) onto the holonomic constraints; farther means the spawn and a constraint
#: disagree, and the config must say where robots start
SPAWN_PROJECTION_TOL = 0.5

_HOLONOMIC = ("circle", "distance", "rigid", "relative_position", "pin", "line", "towing")


def _robots(con: Any) -> list[int]:
    out: list[int] = []
    for attr in ("robots", "robot", "follower", "leader"):
        v = getattr(con, attr, None)
        if v is not None:
            out.extend(v if isinstance(v, list) else [v])
    return out


def _worst_constraint(config: ScenarioConfig, scenario: Any, robot: int) -> str:
    """The config constraint (dotted path and type) most violated at the nominal spawn, among
    the holonomic ones on ``robot`` (else among all)."""
    from formation_env.scenario import Scenario

    nominal = scenario.nominal_spawn[None]
    scored = []
    for k, con in enumerate(config.constraints):
        if con.type not in _HOLONOMIC:
            continue
        one = config.model_copy(update={"constraints": [con]})
        hol, _ = Scenario._constraints(one, scenario.slots, scenario.nominal_spawn)
        res = max((float(np.max(np.abs(h.residual(nominal)))) for h in hol), default=0.0)
        scored.append((robot in _robots(con), res, k, con.type))
    if not scored:
        return "robots.spawn"
    _, _, k, kind = max(scored)
    return f"constraints.{k} ({kind})"


def check_spawn_near_constraints(config: ScenarioConfig, scenario: Any) -> None:
    """Raise :class:`ConfigError` naming the constraint if projecting the nominal spawn onto
    the holonomic constraints moves a robot by more than :data:`SPAWN_PROJECTION_TOL`."""
    if not scenario.model.holonomic:
        return
    nominal = scenario.nominal_spawn
    start = scenario.model.feasible_start(nominal[None])[0]
    moved = np.linalg.norm(start - nominal, axis=-1)
    tol = max(SPAWN_PROJECTION_TOL, 2.0 * float(np.max(scenario.radius)))
    i = int(np.argmax(moved))
    if moved[i] <= tol:
        return
    where = _worst_constraint(config, scenario, i)
    raise ConfigError(
        f"{where}: robot {i}'s nominal spawn {np.round(nominal[i], 3).tolist()} is "
        f"{moved[i]:.1f} m from where the constraint holds (the start projection would move it "
        f"to {np.round(start[i], 3).tolist()}; it corrects at most {tol:g} m): place "
        "robots.spawn near the constraint, or the constraint near the spawn"
    )


def check_goal_clear(config: ScenarioConfig, scenario: Any, world: Any) -> None:
    """Raise :class:`ConfigError` if a fixed goal sends a robot into a static obstacle or out
    of an arena.

    With ``goal.target: slots`` each attracted robot is sent to goal + its slot; with
    ``centroid`` and a shape held by a formation field or constraints, the robots' places are
    the slots around the goal (mass-weighted centroid on it). A goal point inside an obstacle
    is fine when every such place is clear (a ring around a pillar). Region and path goals,
    and moving obstacles, are not checked.
    """
    g = config.goal
    if g.type != "point":
        return
    goal = np.asarray(g.point, dtype=np.float64)
    slots = np.asarray(scenario.slots, dtype=np.float64)
    n = slots.shape[0]
    if g.target == "slots":
        mask = np.asarray(scenario.goal_robots) > 0
        targets, how = goal + slots, "the goal plus its formation slot"
    else:
        if not (scenario.has_formation_field or scenario.model.holonomic):
            return  # a free shape can put its centroid anywhere, even inside a thin obstacle
        w = scenario.model.mass / scenario.model.mass.sum()
        mask = np.ones(n, dtype=bool)
        targets, how = goal + slots - w @ slots, "its place in the formation around the goal"
    radius = np.asarray(scenario.radius, dtype=np.float64)
    if world.elements:
        dist = world.element_distances(targets[None], 0.0)[0][0]  # (N, E), negative inside
        static = np.array([not el.motion.moving for el in world.elements])
        clear = np.where(mask[:, None] & static[None], dist - radius[:, None], np.inf)
        i, e = np.unravel_index(int(np.argmin(clear)), clear.shape)
        if clear[i, e] < 0:
            raise ConfigError(
                f"goal.point: robot {i}'s target {np.round(targets[i], 3).tolist()} ({how}) is "
                f"inside an obstacle or nearer to it than the robot's radius: "
                f"{world.elements[e].label}, clearance {clear[i, e]:.3g} m for radius "
                f"{radius[i]:g}; the team would press against it and never arrive: move "
                "goal.point or the obstacle"
            )
    for k, o in enumerate(config.obstacles):
        if not isinstance(o, WallsObs):
            continue
        x0, y0, x1, y1 = o.bounds
        out = mask & (
            (targets[:, 0] < x0) | (targets[:, 0] > x1) | (targets[:, 1] < y0) | (targets[:, 1] > y1)
        )
        if np.any(out):
            i = int(np.argmax(out))
            raise ConfigError(
                f"goal.point: robot {i}'s target {np.round(targets[i], 3).tolist()} ({how}) is "
                f"outside the arena of obstacle {k} (walls, bounds {list(o.bounds)}): no robot can "
                "get there; move goal.point inside the walls"
            )
