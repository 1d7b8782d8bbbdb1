"""Bad input raises the project's errors, with a message naming the argument and the problem.

Every error is a :mod:`formation_env.errors` class (ShapeError, NonFiniteError,
InfeasibleConstraintsError — all ValueError subclasses); nothing may escape as an
IndexError, LinAlgError or bare numpy broadcasting ValueError. Each case asserts the
exact error class and a message pattern (argument name + problem).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from formation_env.errors import (
    FormationError,
    InfeasibleConstraintsError,
    NonFiniteError,
    ShapeError,
)
from formation_env.law import (
    CAR,
    CentroidGoal,
    CircleConstraint,
    CirclePath,
    DisplacementFormation,
    DistanceConstraint,
    DistanceFormation,
    EqualSpeedConstraint,
    FieldContext,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    LineConstraint,
    NoSlipConstraint,
    ObstacleGeometry,
    ObstacleRepulsion,
    ParallelHeadingConstraint,
    PinConstraint,
    PolylinePath,
    PursuitConstraint,
    RelativePositionConstraint,
    RigidConstraint,
    RobotRepulsion,
    StaticTarget,
    TowingConstraint,
    UniformField,
    VehicleSpec,
    evaluate_fields,
    law_step,
    span_direction,
    tangent_basis,
)

B, N = 3, 4
POS = np.random.default_rng(0).uniform(-2, 2, size=(B, N, 2))
CTX = FieldContext(np.zeros(B))
GOAL = GoalAttraction(1.0, StaticTarget([0.0, 0.0]), np.zeros((N, 2)))
EDGES = np.array([[0, 1], [1, 2], [2, 3]])


def nan_at(arr: np.ndarray, idx, value=np.nan) -> np.ndarray:
    out = np.array(arr, dtype=np.float64, copy=True)
    out[idx] = value
    return out


def geometry(k: int = 2, **override) -> ObstacleGeometry:
    rng = np.random.default_rng(1)
    ang = rng.uniform(0, 2 * np.pi, (B, N, k))
    parts = dict(
        distance=rng.uniform(0.3, 2.0, (B, N, k)),
        normal=np.stack([np.cos(ang), np.sin(ang)], -1),
        rho=rng.uniform(0.5, 3.0, (B, N, k)),
        mask=np.ones((B, N, k), dtype=bool),
    )
    parts.update(override)
    return ObstacleGeometry(**parts)


OBST = ObstacleRepulsion(0.5, 1.0, np.full(N, 0.2), min_clearance=0.05)


def obst_eval(geo: ObstacleGeometry):
    return OBST.evaluate(POS, FieldContext(np.zeros(B), geo))


def case(id_, fn, exc, match):
    return pytest.param(fn, exc, match, id=id_)


def check_raises(fn, exc, match) -> None:
    with pytest.raises(FormationError, match=match) as info:
        fn()
    assert type(info.value) is exc, f"expected {exc.__name__}, got {type(info.value).__name__}"
    assert isinstance(info.value, ValueError)


# ----------------------------------------------------------------------------- field terms

FIELD_EVAL_CASES = [
    case(
        "pos-last-axis",
        lambda: GOAL.evaluate(np.zeros((B, N, 3)), CTX),
        ShapeError,
        re.escape("GoalAttraction: pos must have shape (B, 4, 2), got (3, 4, 3)"),
    ),
    case(
        "pos-wrong-N",
        lambda: DisplacementFormation(N, EDGES, np.ones((3, 2))).evaluate(POS[:, :3], CTX),
        ShapeError,
        r"DisplacementFormation: pos must have shape \(B, 4, 2\), got \(3, 3, 2\)",
    ),
    case(
        "pos-2d",
        lambda: RobotRepulsion(np.full(N, 0.1), 1.0, 1.0).evaluate(POS[0], CTX),
        ShapeError,
        r"RobotRepulsion: pos must have shape \(B, 4, 2\), got \(4, 2\)",
    ),
    case(
        "evaluate-fields-pos-1d",
        lambda: evaluate_fields([GOAL], np.zeros(8), CTX),
        ShapeError,
        r"evaluate_fields: pos must have shape \(B, N, 2\), got \(8,\)",
    ),
    case(
        "pos-nan",
        lambda: GOAL.evaluate(nan_at(POS, (1, 2, 0)), CTX),
        NonFiniteError,
        r"GoalAttraction: pos: holds 1 non-finite value.*first at index \(1, 2, 0\)",
    ),
    case(
        "pos-inf",
        lambda: DistanceFormation(N, EDGES, 1.0).evaluate(nan_at(POS, (0, 3, 1), np.inf), CTX),
        NonFiniteError,
        r"DistanceFormation: pos: holds 1 non-finite",
    ),
    case(
        "pos-nan-in-sum",
        lambda: evaluate_fields([], nan_at(POS, (2, 0, 0)), CTX),
        NonFiniteError,
        r"evaluate_fields: pos: holds 1 non-finite",
    ),
    case(
        "uniform-pos-nan",
        lambda: UniformField([1.0, 0.0], np.ones(N)).evaluate(nan_at(POS, (0, 0, 0)), CTX),
        NonFiniteError,
        r"UniformField: pos: holds",
    ),
    case(
        "obstacle-pos-nan",
        lambda: OBST.evaluate(nan_at(POS, (0, 1, 1)), FieldContext(np.zeros(B), geometry())),
        NonFiniteError,
        r"ObstacleRepulsion: pos: holds",
    ),
    case(
        "t-wrong-batch",
        lambda: GOAL.evaluate(POS, FieldContext(np.zeros(B + 2))),
        ShapeError,
        r"GoalAttraction: ctx\.t: expected shape \(3\), got \(5,\)",
    ),
    case(
        "t-2d",
        lambda: GoalAttraction(1.0, CirclePath([0, 0], 1.0, 1.0), np.zeros((N, 2))).evaluate(
            POS, FieldContext(np.zeros((B, 1)))
        ),
        ShapeError,
        r"GoalAttraction: ctx\.t: expected shape \(3\), got \(3, 1\)",
    ),
    case(
        "t-nan",
        lambda: CentroidGoal(1.0, CirclePath([0, 0], 1.0, 1.0), np.ones(N)).evaluate(
            POS, FieldContext(np.array([0.0, np.nan, 1.0]))
        ),
        NonFiniteError,
        r"CentroidGoal: ctx\.t: holds 1 non-finite",
    ),
    case(
        "batched-offsets-vs-batch",
        lambda: GoalAttraction(1.0, StaticTarget([0, 0]), np.zeros((B + 2, N, 2))).evaluate(
            POS, CTX
        ),
        ShapeError,
        r"GoalAttraction\.offsets: shape \(5, 4, 2\) does not broadcast to \(3, 4, 2\)",
    ),
    case(
        "batched-target-vs-batch",
        lambda: GoalAttraction(1.0, StaticTarget(np.zeros((B + 1, 2))), np.zeros((N, 2))).evaluate(
            POS, CTX
        ),
        ShapeError,
        r"StaticTarget\.point: shape \(4, 2\) does not broadcast to \(3, 2\)",
    ),
    case(
        "centroid-batched-target-vs-batch",
        lambda: CentroidGoal(1.0, StaticTarget(np.zeros((B + 1, 2))), np.ones(N)).evaluate(
            POS, CTX
        ),
        ShapeError,
        r"StaticTarget\.point: shape \(4, 2\) does not broadcast",
    ),
    case(
        "batched-scale-vs-batch",
        lambda: DisplacementFormation(N, EDGES, np.ones((3, 2)), scale=np.ones(B + 1)).evaluate(
            POS, CTX
        ),
        ShapeError,
        r"DisplacementFormation\.scale: shape \(4,\) does not broadcast to \(3,\)",
    ),
    case(
        "batched-rotation-vs-batch",
        lambda: DisplacementFormation(N, EDGES, np.ones((3, 2)), rotation=np.ones(2)).evaluate(
            POS, CTX
        ),
        ShapeError,
        r"DisplacementFormation\.rotation: shape \(2,\) does not broadcast",
    ),
    case(
        "batched-edge-offsets-vs-batch",
        lambda: DisplacementFormation(N, EDGES, np.ones((B + 1, 3, 2))).evaluate(POS, CTX),
        ShapeError,
        r"DisplacementFormation\.offsets: shape \(4, 3, 2\) does not broadcast",
    ),
    case(
        "batched-distances-vs-batch",
        lambda: DistanceFormation(N, EDGES, np.ones((B + 1, 3))).evaluate(POS, CTX),
        ShapeError,
        r"DistanceFormation\.distances: shape \(4, 3\) does not broadcast",
    ),
    case(
        "batched-force-vs-batch",
        lambda: UniformField(np.ones((B + 1, 2)), np.ones(N)).evaluate(POS, CTX),
        ShapeError,
        r"UniformField\.force: shape \(4, 2\) does not broadcast",
    ),
    case(
        "geometry-normal-shape",
        lambda: obst_eval(geometry(normal=np.ones((B, N, 3, 2)))),
        ShapeError,
        r"ctx\.obstacles\.normal: expected shape \(3, 4, 2, 2\), got \(3, 4, 3, 2\)",
    ),
    case(
        "geometry-wrong-N",
        lambda: obst_eval(ObstacleGeometry.empty(B, N + 1)),
        ShapeError,
        r"ctx\.obstacles\.distance: expected shape \(3, 4, \*\), got \(3, 5, 0\)",
    ),
    case(
        "geometry-mask-shape",
        lambda: obst_eval(geometry(mask=np.ones((B, N), dtype=bool))),
        ShapeError,
        r"ctx\.obstacles\.mask: expected shape \(3, 4, 2\), got \(3, 4\)",
    ),
    case(
        "geometry-distance-nan",
        lambda: obst_eval(geometry(distance=nan_at(geometry().distance, (2, 1, 0)))),
        NonFiniteError,
        r"ctx\.obstacles\.distance: 1 real \(mask True\) entries are NaN or inf, first at "
        r"\(env, robot, shape\) \(2, 1, 0\)",
    ),
    case(
        "geometry-normal-inf",
        lambda: obst_eval(geometry(normal=nan_at(geometry().normal, (0, 0, 1, 1), np.inf))),
        NonFiniteError,
        r"ctx\.obstacles\.normal: 1 real",
    ),
    case(
        "geometry-rho-nan",
        lambda: obst_eval(geometry(rho=nan_at(geometry().rho, (1, 3, 1)))),
        NonFiniteError,
        r"ctx\.obstacles\.rho: 1 real \(mask True\) entries are NaN",
    ),
]


@pytest.mark.parametrize("fn, exc, match", FIELD_EVAL_CASES)
def test_field_evaluate_bad_input(fn, exc, match):
    check_raises(fn, exc, match)


def test_obstacle_padding_may_hold_anything_and_rho_may_be_inf():
    """Masked-out (padding) entries are ignored even if NaN; rho = inf is a flat face."""
    geo = geometry(k=2)
    mask = geo.mask.copy()
    mask[:, :, 1] = False
    junk = ObstacleGeometry(
        nan_at(geo.distance, (slice(None), slice(None), 1)),
        nan_at(geo.normal, (slice(None), slice(None), 1)),
        nan_at(geo.rho, (slice(None), slice(None), 1), np.inf),
        mask,
    )
    one = ObstacleGeometry(
        geo.distance[..., :1], geo.normal[:, :, :1], geo.rho[..., :1], geo.mask[..., :1]
    )
    ev, ref = obst_eval(junk), obst_eval(one)
    assert np.any(ref.value > 0), "the real shape must be within d0 for this to test anything"
    np.testing.assert_array_equal(ev.value, ref.value)
    np.testing.assert_array_equal(ev.grad, ref.grad)
    np.testing.assert_array_equal(ev.hess, ref.hess)
    flat = obst_eval(geometry(rho=np.full((B, N, 2), np.inf)))
    assert np.all(np.isfinite(flat.hess))


FIELD_CONSTRUCTION_CASES = [
    case(
        "goal-stiffness-0",
        lambda: GoalAttraction(0.0, StaticTarget([0, 0]), np.zeros((N, 2))),
        ShapeError,
        r"GoalAttraction\.stiffness: must be positive, got 0\.0",
    ),
    case(
        "goal-stiffness-nan",
        lambda: GoalAttraction(np.nan, StaticTarget([0, 0]), np.zeros((N, 2))),
        ShapeError,
        r"GoalAttraction\.stiffness: must be positive, got nan",
    ),
    case(
        "goal-offsets-1d",
        lambda: GoalAttraction(1.0, StaticTarget([0, 0]), np.zeros(N)),
        ShapeError,
        r"GoalAttraction\.offsets: expected \(N, 2\) or \(B, N, 2\), got \(4,\)",
    ),
    case(
        "goal-offsets-nan",
        lambda: GoalAttraction(1.0, StaticTarget([0, 0]), nan_at(np.zeros((N, 2)), (1, 1))),
        NonFiniteError,
        r"GoalAttraction\.offsets: holds 1 non-finite",
    ),
    case(
        "goal-weights-length",
        lambda: GoalAttraction(1.0, StaticTarget([0, 0]), np.zeros((N, 2)), weights=np.ones(N + 1)),
        ShapeError,
        r"GoalAttraction\.weights: expected shape \(4\), got \(5,\)",
    ),
    case(
        "goal-weights-negative",
        lambda: GoalAttraction(1.0, StaticTarget([0, 0]), np.zeros((N, 2)), weights=[1, 1, -1, 1]),
        ShapeError,
        r"GoalAttraction\.weights: every entry must be non-negative.*index \(2,\)",
    ),
    case(
        "goal-huber-0",
        lambda: GoalAttraction(1.0, StaticTarget([0, 0]), np.zeros((N, 2)), huber_radius=0.0),
        ShapeError,
        r"GoalAttraction\.huber_radius: must be positive",
    ),
    case(
        "centroid-mass-0",
        lambda: CentroidGoal(1.0, StaticTarget([0, 0]), [1.0, 0.0, 1.0]),
        ShapeError,
        r"CentroidGoal\.mass: every entry must be positive",
    ),
    case(
        "centroid-huber-negative",
        lambda: CentroidGoal(1.0, StaticTarget([0, 0]), np.ones(N), huber_radius=-1.0),
        ShapeError,
        r"CentroidGoal\.huber_radius: must be positive, got -1\.0",
    ),
    case(
        "static-target-shape",
        lambda: StaticTarget([0.0, 1.0, 2.0]),
        ShapeError,
        r"StaticTarget\.point: expected shape \(2,\) or \(B, 2\), got \(3,\)",
    ),
    case(
        "static-target-nan",
        lambda: StaticTarget([0.0, np.nan]),
        NonFiniteError,
        r"StaticTarget\.point: holds 1 non-finite",
    ),
    case(
        "polyline-one-waypoint",
        lambda: PolylinePath([[0.0, 0.0]], 1.0),
        ShapeError,
        r"PolylinePath\.waypoints: need at least 2 waypoints, got 1",
    ),
    case(
        "polyline-repeated-waypoint",
        lambda: PolylinePath([[0, 0], [1, 0], [1, 0]], 1.0),
        ShapeError,
        r"PolylinePath\.waypoints: consecutive waypoints must differ",
    ),
    case(
        "polyline-speed-0",
        lambda: PolylinePath([[0, 0], [1, 0]], 0.0),
        ShapeError,
        r"PolylinePath\.speed: must be positive",
    ),
    case(
        "polyline-speed-inf",
        lambda: PolylinePath([[0, 0], [1, 0]], np.inf),
        ShapeError,
        r"PolylinePath\.speed: must be positive and finite, got inf",
    ),
    case(
        "circle-path-radius-0",
        lambda: CirclePath([0, 0], 0.0, 1.0),
        ShapeError,
        r"CirclePath\.radius: must be positive",
    ),
    case(
        "circle-path-speed-nan",
        lambda: CirclePath([0, 0], 1.0, np.nan),
        NonFiniteError,
        r"CirclePath\.angular_speed: must be finite",
    ),
    case(
        "obstacle-eta-0",
        lambda: ObstacleRepulsion(0.0, 1.0, np.ones(N)),
        ShapeError,
        r"ObstacleRepulsion: need eta > 0.*eta=0\.0",
    ),
    case(
        "obstacle-eta-inf",
        lambda: ObstacleRepulsion(np.inf, 1.0, np.ones(N)),
        ShapeError,
        r"ObstacleRepulsion: need eta > 0.*eta=inf",
    ),
    case(
        "obstacle-min-clearance-above-d0",
        lambda: ObstacleRepulsion(1.0, 0.5, np.ones(N), min_clearance=0.6),
        ShapeError,
        r"ObstacleRepulsion: .*0 < min_clearance < d0.*min_clearance=0\.6",
    ),
    case(
        "obstacle-radius-negative",
        lambda: ObstacleRepulsion(1.0, 1.0, [0.1, -0.1]),
        ShapeError,
        r"ObstacleRepulsion\.radius: every entry must be non-negative",
    ),
    case(
        "uniform-force-shape",
        lambda: UniformField([1.0, 2.0, 3.0], np.ones(N)),
        ShapeError,
        r"UniformField\.force: expected \(2,\) or \(B, 2\), got \(3,\)",
    ),
    case(
        "uniform-weights-nan",
        lambda: UniformField([1.0, 2.0], [1.0, np.nan]),
        NonFiniteError,
        r"UniformField\.weights: holds 1 non-finite",
    ),
    case(
        "displacement-self-edge",
        lambda: DisplacementFormation(N, [[1, 1]], np.ones((1, 2))),
        ShapeError,
        r"DisplacementFormation\.edges: an edge joins a robot to itself: \[1, 1\]",
    ),
    case(
        "displacement-edge-out-of-range",
        lambda: DisplacementFormation(N, [[0, 4]], np.ones((1, 2))),
        ShapeError,
        r"DisplacementFormation\.edges: robot indices must lie in \[0, 4\)",
    ),
    case(
        "displacement-float-edges",
        lambda: DisplacementFormation(N, [[0.0, 1.0]], np.ones((1, 2))),
        ShapeError,
        r"DisplacementFormation\.edges: expected an integer array of robot pairs",
    ),
    case(
        "displacement-offsets-shape",
        lambda: DisplacementFormation(N, EDGES, np.ones((2, 2))),
        ShapeError,
        r"DisplacementFormation\.offsets: expected shape \(3, 2\) or \(B, 3, 2\), got \(2, 2\)",
    ),
    case(
        "displacement-weights-negative",
        lambda: DisplacementFormation(N, EDGES, np.ones((3, 2)), weights=-1.0),
        ShapeError,
        r"DisplacementFormation\.weights: every entry must be non-negative",
    ),
    case(
        "displacement-scale-nan",
        lambda: DisplacementFormation(N, EDGES, np.ones((3, 2)), scale=np.nan),
        NonFiniteError,
        r"DisplacementFormation\.scale: holds 1 non-finite",
    ),
    case(
        "displacement-rotation-2d",
        lambda: DisplacementFormation(N, EDGES, np.ones((3, 2)), rotation=np.zeros((B, 1))),
        ShapeError,
        r"DisplacementFormation\.rotation: expected a scalar or shape \(B,\), got \(3, 1\)",
    ),
    case(
        "distance-formation-zero",
        lambda: DistanceFormation(N, EDGES, [1.0, 0.0, 1.0]),
        ShapeError,
        r"DistanceFormation\.distances: every entry must be positive.*index \(1,\)",
    ),
    case(
        "distance-formation-length",
        lambda: DistanceFormation(N, EDGES, [1.0, 1.0]),
        ShapeError,
        r"DistanceFormation\.distances: expected shape \(3,\) or \(B, 3\), got \(2,\)",
    ),
    case(
        "robot-repulsion-self-pair",
        lambda: RobotRepulsion(np.ones(N), 1.0, 1.0, pairs=[[2, 2]]),
        ShapeError,
        r"RobotRepulsion\.pairs: an edge joins a robot to itself",
    ),
    case(
        "robot-repulsion-pair-out-of-range",
        lambda: RobotRepulsion(np.ones(N), 1.0, 1.0, pairs=[[0, 9]]),
        ShapeError,
        r"RobotRepulsion\.pairs: robot indices must lie in \[0, 4\)",
    ),
    case(
        "robot-repulsion-min-clearance",
        lambda: RobotRepulsion(np.ones(N), 1.0, 1.0, min_clearance=0.0),
        ShapeError,
        r"RobotRepulsion: need .*0 < min_clearance < d0",
    ),
]


@pytest.mark.parametrize("fn, exc, match", FIELD_CONSTRUCTION_CASES)
def test_field_construction_bad_input(fn, exc, match):
    check_raises(fn, exc, match)


# ----------------------------------------------------------------------------- span_direction

G = np.random.default_rng(2).normal(size=(B, 2 * N))
HESS = np.tile(np.eye(2 * N), (B, 1, 1))
MASS = np.array([1.0, 2.0, 1.5, 0.5])

SPAN_CASES = [
    case(
        "grad-1d",
        lambda: span_direction(G[0], HESS, MASS),
        ShapeError,
        r"span_direction: grad: expected shape \(\*, \*\), got \(8,\)",
    ),
    case(
        "hess-shape",
        lambda: span_direction(G, HESS[:, :7], MASS),
        ShapeError,
        r"span_direction: hess: expected shape \(3, 8, 8\), got \(3, 7, 8\)",
    ),
    case(
        "hess-batch",
        lambda: span_direction(G, HESS[:2], MASS),
        ShapeError,
        r"span_direction: hess: expected shape \(3, 8, 8\), got \(2, 8, 8\)",
    ),
    case(
        "grad-t-shape",
        lambda: span_direction(G, HESS, MASS, grad_t=np.zeros((B, 6))),
        ShapeError,
        r"span_direction: grad_t: expected shape \(3, 8\), got \(3, 6\)",
    ),
    case(
        "tangent-shape",
        lambda: span_direction(G, HESS, MASS, tangent=np.zeros((B, 6, 2))),
        ShapeError,
        r"span_direction: tangent: expected shape \(3, 8, \*\), got \(3, 6, 2\)",
    ),
    case(
        "mass-length",
        lambda: span_direction(G, HESS, np.ones(N + 1)),
        ShapeError,
        r"span_direction: mass must have shape \(4,\) or \(3, 4\), got \(5,\)",
    ),
    case(
        "mass-batch",
        lambda: span_direction(G, HESS, np.ones((B + 1, N))),
        ShapeError,
        r"span_direction: mass must have shape \(4,\) or \(3, 4\), got \(4, 4\)",
    ),
    case(
        "mass-zero",
        lambda: span_direction(G, HESS, np.array([1.0, 0.0, 1.0, 1.0])),
        ShapeError,
        r"span_direction: mass: every entry must be positive",
    ),
    case(
        "mass-negative-batched",
        lambda: span_direction(G, HESS, nan_at(np.ones((B, N)), (2, 3), -1.0)),
        ShapeError,
        r"span_direction: mass: every entry must be positive.*index \(2, 3\)",
    ),
    case(
        "mass-nan",
        lambda: span_direction(G, HESS, nan_at(MASS, 1)),
        NonFiniteError,
        r"span_direction: mass: holds 1 non-finite",
    ),
    case(
        "grad-nan",
        lambda: span_direction(nan_at(G, (1, 5)), HESS, MASS),
        NonFiniteError,
        r"span_direction: grad: holds 1 non-finite.*\(1, 5\)",
    ),
    case(
        "hess-inf",
        lambda: span_direction(G, nan_at(HESS, (0, 2, 3), np.inf), MASS),
        NonFiniteError,
        r"span_direction: hess: holds 1 non-finite.*\(0, 2, 3\)",
    ),
    case(
        "grad-t-nan",
        lambda: span_direction(G, HESS, MASS, grad_t=nan_at(np.zeros((B, 8)), (0, 0))),
        NonFiniteError,
        r"span_direction: grad_t: holds 1 non-finite",
    ),
    case(
        "tangent-nan",
        lambda: span_direction(G, HESS, MASS, tangent=nan_at(np.zeros((B, 8, 3)), (0, 0, 0))),
        NonFiniteError,
        r"span_direction: tangent: holds 1 non-finite",
    ),
    case(
        "mu-floor-0",
        lambda: span_direction(G, HESS, MASS, mu_floor=0.0),
        ShapeError,
        r"span_direction: mu_floor must be positive",
    ),
    case(
        "tau-negative",
        lambda: span_direction(G, HESS, MASS, tau=-1.0),
        ShapeError,
        r"span_direction: tau must be positive",
    ),
    case(
        "tangent-basis-2d",
        lambda: tangent_basis(np.zeros((B, 8))),
        ShapeError,
        r"tangent_basis: jac: expected shape \(\*, \*, \*\), got \(3, 8\)",
    ),
]


@pytest.mark.parametrize("fn, exc, match", SPAN_CASES)
def test_span_direction_bad_input(fn, exc, match):
    check_raises(fn, exc, match)


# Gaps found in span.py and fixed there; these tests keep them fixed.


def test_span_direction_odd_coordinate_count_names_grad():
    check_raises(
        lambda: span_direction(np.zeros((B, 5)), np.zeros((B, 5, 5)), np.ones(2)),
        ShapeError,
        r"span_direction: grad: .*even",
    )


def test_span_direction_rank_deficient_tangent():
    check_raises(
        lambda: span_direction(G, HESS, MASS, tangent=np.zeros((B, 8, 2))),
        ShapeError,
        r"span_direction: tangent",
    )


def test_tangent_basis_nan():
    check_raises(
        lambda: tangent_basis(np.full((B, 1, 8), np.nan)), NonFiniteError, r"tangent_basis: jac"
    )


# ----------------------------------------------------------------------------- law_step

MODEL = FormationModel(
    np.ones(N),
    fields=(GoalAttraction(1.0, StaticTarget([0.0, 0.0]), np.zeros((N, 2))),),
    holonomic=(DistanceConstraint(0, 1, 1.0),),
)
STATE = LawState.at_rest(MODEL.feasible_start(POS))


def with_state(**kw) -> LawState:
    parts = dict(pos=STATE.pos, heading=STATE.heading, t=STATE.t, vel=STATE.vel)
    parts.update(kw)
    return LawState(**parts)


def _obstacle_model():
    return FormationModel(np.ones(N), fields=(OBST,))


STEP_CASES = [
    case(
        "pos-wrong-N",
        lambda: law_step(MODEL, LawState.at_rest(POS[:, :3])),
        ShapeError,
        r"state\.pos: expected shape \(\*, 4, 2\), got \(3, 3, 2\)",
    ),
    case(
        "pos-4d",
        lambda: law_step(MODEL, with_state(pos=POS[..., None])),
        ShapeError,
        r"state\.pos: expected shape \(\*, 4, 2\), got \(3, 4, 2, 1\)",
    ),
    case(
        "pos-nan",
        lambda: law_step(MODEL, with_state(pos=nan_at(STATE.pos, (2, 1, 0)))),
        NonFiniteError,
        r"state\.pos: holds 1 non-finite value.*\(2, 1, 0\)",
    ),
    case(
        "pos-inf",
        lambda: law_step(MODEL, with_state(pos=nan_at(STATE.pos, (0, 0, 1), -np.inf))),
        NonFiniteError,
        r"state\.pos: holds 1 non-finite",
    ),
    case(
        "heading-shape",
        lambda: law_step(MODEL, with_state(heading=np.zeros((B, N + 1)))),
        ShapeError,
        r"state\.heading: expected shape \(3, 4\), got \(3, 5\)",
    ),
    case(
        "heading-nan",
        lambda: law_step(MODEL, with_state(heading=nan_at(STATE.heading, (1, 1)))),
        NonFiniteError,
        r"state\.heading: holds 1 non-finite",
    ),
    case(
        "t-shape",
        lambda: law_step(MODEL, with_state(t=np.zeros(B + 1))),
        ShapeError,
        r"state\.t: expected shape \(3\), got \(4,\)",
    ),
    case(
        "vel-shape",
        lambda: law_step(MODEL, with_state(vel=np.zeros((B, N)))),
        ShapeError,
        r"state\.vel: expected shape \(3, 4, 2\), got \(3, 4\)",
    ),
    case(
        "lam-shape",
        lambda: law_step(MODEL, STATE, lam=np.zeros((B, N, 2))),
        ShapeError,
        r"lam: expected shape \(3, 4, 2, 2\), got \(3, 4, 2\)",
    ),
    case(
        "lam-batch",
        lambda: law_step(MODEL, STATE, lam=np.tile(np.eye(2), (B + 1, N, 1, 1))),
        ShapeError,
        r"lam: expected shape \(3, 4, 2, 2\), got \(4, 4, 2, 2\)",
    ),
    case(
        "lam-nan",
        lambda: law_step(MODEL, STATE, lam=nan_at(np.tile(np.eye(2), (B, N, 1, 1)), (1, 2, 0, 1))),
        NonFiniteError,
        r"lam: holds 1 non-finite value.*\(1, 2, 0, 1\)",
    ),
    case(
        "lam-inf",
        lambda: law_step(
            MODEL, STATE, lam=nan_at(np.tile(np.eye(2), (B, N, 1, 1)), (0, 0, 0, 0), np.inf)
        ),
        NonFiniteError,
        r"lam: holds 1 non-finite",
    ),
    case(
        "vel-override-shape",
        lambda: law_step(MODEL, STATE, vel_override=np.zeros((B, N))),
        ShapeError,
        r"vel_override: expected shape \(3, 4, 2\), got \(3, 4\)",
    ),
    case(
        "vel-override-nan",
        lambda: law_step(MODEL, STATE, vel_override=nan_at(np.zeros((B, N, 2)), (0, 1, 1))),
        NonFiniteError,
        r"vel_override: holds 1 non-finite",
    ),
    case(
        "fields-wrong-N",
        lambda: law_step(
            MODEL, STATE, fields=[GoalAttraction(1.0, StaticTarget([0, 0]), np.zeros((N + 1, 2)))]
        ),
        ShapeError,
        r"GoalAttraction: pos must have shape \(B, 5, 2\), got \(3, 4, 2\)",
    ),
    case(
        "geometry-fn-nan",
        lambda: law_step(
            _obstacle_model(),
            STATE,
            geometry_fn=lambda p, t: geometry(distance=nan_at(geometry().distance, (0, 0, 0))),
        ),
        NonFiniteError,
        r"geometry_fn: returned NaN or inf for 1 obstacle entries",
    ),
    case(
        "geometry-fn-wrong-N",
        lambda: law_step(
            _obstacle_model(), STATE, geometry_fn=lambda p, t: ObstacleGeometry.empty(B, N - 1)
        ),
        ShapeError,
        r"geometry_fn: expected distance/rho/mask of shape \(B, N, K\) = \(3, 4, K\)",
    ),
]


@pytest.mark.parametrize("fn, exc, match", STEP_CASES)
def test_law_step_bad_input(fn, exc, match):
    check_raises(fn, exc, match)


def test_law_step_valid_input_runs():
    """Positive control for the cases above: the unmodified state and λ = I are accepted."""
    new, info = law_step(MODEL, STATE, lam=np.tile(np.eye(2), (B, N, 1, 1)))
    assert new.pos.shape == (B, N, 2) and np.all(np.isfinite(new.pos))
    assert np.all(info.holonomic_residual <= 1e-9)


# ----------------------------------------------------------------------------- model, constraints

MODEL_CASES = [
    case(
        "mass-zero",
        lambda: FormationModel(np.array([1.0, 0.0, 1.0])),
        ShapeError,
        r"FormationModel\.mass: every entry must be positive.*index \(1,\)",
    ),
    case(
        "mass-negative",
        lambda: FormationModel(np.array([1.0, 1.0, -2.0])),
        ShapeError,
        r"FormationModel\.mass: every entry must be positive.*-2\.0.*index \(2,\)",
    ),
    case(
        "mass-nan",
        lambda: FormationModel(np.array([1.0, np.nan])),
        NonFiniteError,
        r"FormationModel\.mass: holds 1 non-finite",
    ),
    case(
        "mass-inf",
        lambda: FormationModel(np.array([np.inf, 1.0])),
        NonFiniteError,
        r"FormationModel\.mass: holds 1 non-finite",
    ),
    case(
        "mass-empty",
        lambda: FormationModel(np.zeros(0)),
        ShapeError,
        r"FormationModel\.mass: a team needs at least one robot",
    ),
    case(
        "mass-2d",
        lambda: FormationModel(np.ones((2, 3))),
        ShapeError,
        r"FormationModel\.mass: expected shape \(\*\), got \(2, 3\)",
    ),
    case(
        "vehicles-count",
        lambda: FormationModel(np.ones(3), vehicles=VehicleSpec.uniform(4)),
        ShapeError,
        r"FormationModel\.vehicles: describes 4 robots, mass has 3",
    ),
    case(
        "distance-robot-out-of-range",
        lambda: FormationModel(np.ones(3), holonomic=(DistanceConstraint(0, 3, 1.0),)),
        ShapeError,
        r"DistanceConstraint\(robots=\[0, 3\]\): robot index 3 out of range for 3 robots",
    ),
    case(
        "circle-robot-out-of-range",
        lambda: FormationModel(np.ones(3), holonomic=(CircleConstraint(5, [0, 0], 1.0),)),
        ShapeError,
        r"CircleConstraint\(robots=\[5\]\): robot index 5 out of range for 3 robots",
    ),
    case(
        "rigid-robot-out-of-range",
        lambda: FormationModel(
            np.ones(3), holonomic=(RigidConstraint([[0, 1], [1, 7]], [1.0, 1.0]),)
        ),
        ShapeError,
        r"RigidConstraint\(robots=\[0, 1, 7\]\): robot index 7 out of range",
    ),
    case(
        "pin-robot-out-of-range",
        lambda: FormationModel(np.ones(2), holonomic=(PinConstraint(2, [0, 0]),)),
        ShapeError,
        r"PinConstraint\(robots=\[2\]\): robot index 2 out of range for 2 robots",
    ),
    case(
        "towing-robot-out-of-range",
        lambda: FormationModel(np.ones(3), velocity=(TowingConstraint(0, 3),)),
        ShapeError,
        r"TowingConstraint\(robots=\[0, 3\]\): robot index 3 out of range",
    ),
    case(
        "equal-speed-robot-out-of-range",
        lambda: FormationModel(np.ones(3), velocity=(EqualSpeedConstraint(4, 0),)),
        ShapeError,
        r"EqualSpeedConstraint\(robots=\[4, 0\]\): robot index 4 out of range",
    ),
    case(
        "feasible-start-shape",
        lambda: MODEL.feasible_start(np.zeros((B, N + 1, 2))),
        ShapeError,
        r"pos: expected shape \(\*, 4, 2\), got \(3, 5, 2\)",
    ),
    case(
        "feasible-start-nan",
        lambda: MODEL.feasible_start(nan_at(POS, (0, 0, 0))),
        NonFiniteError,
        r"pos: holds 1 non-finite",
    ),
]


@pytest.mark.parametrize("fn, exc, match", MODEL_CASES)
def test_model_bad_input(fn, exc, match):
    check_raises(fn, exc, match)


CONSTRAINT_CASES = [
    case(
        "circle-radius-0",
        lambda: CircleConstraint(0, [0, 0], 0.0),
        ShapeError,
        r"CircleConstraint\.radius: must be positive, got 0\.0",
    ),
    case(
        "circle-radius-negative",
        lambda: CircleConstraint(0, [0, 0], -1.5),
        ShapeError,
        r"CircleConstraint\.radius: must be positive, got -1\.5",
    ),
    case(
        "circle-radius-nan",
        lambda: CircleConstraint(0, [0, 0], np.nan),
        ShapeError,
        r"CircleConstraint\.radius: must be positive, got nan",
    ),
    case(
        "circle-center-shape",
        lambda: CircleConstraint(0, [0, 0, 0], 1.0),
        ShapeError,
        r"CircleConstraint\.center: expected shape \(2\), got \(3,\)",
    ),
    case(
        "circle-center-nan",
        lambda: CircleConstraint(0, [np.nan, 0], 1.0),
        NonFiniteError,
        r"CircleConstraint\.center: holds 1 non-finite",
    ),
    case(
        "circle-robot-negative",
        lambda: CircleConstraint(-1, [0, 0], 1.0),
        ShapeError,
        r"CircleConstraint\.robot: expected a non-negative robot index, got -1",
    ),
    case(
        "circle-robot-float",
        lambda: CircleConstraint(1.0, [0, 0], 1.0),
        ShapeError,
        r"CircleConstraint\.robot: expected a non-negative robot index, got 1\.0",
    ),
    case(
        "circle-robot-bool",
        lambda: CircleConstraint(True, [0, 0], 1.0),
        ShapeError,
        r"CircleConstraint\.robot: expected a non-negative robot index, got True",
    ),
    case(
        "distance-same-robot",
        lambda: DistanceConstraint(2, 2, 1.0),
        ShapeError,
        r"DistanceConstraint: i and j must differ, got 2",
    ),
    case(
        "distance-length-0",
        lambda: DistanceConstraint(0, 1, 0.0),
        ShapeError,
        r"DistanceConstraint\.length: must be positive, got 0\.0",
    ),
    case(
        "distance-length-negative",
        lambda: DistanceConstraint(0, 1, -1.0),
        ShapeError,
        r"DistanceConstraint\.length: must be positive, got -1\.0",
    ),
    case(
        "distance-robot-negative",
        lambda: DistanceConstraint(0, -3, 1.0),
        ShapeError,
        r"DistanceConstraint\.j: expected a non-negative robot index, got -3",
    ),
    case(
        "rigid-self-pair",
        lambda: RigidConstraint([[0, 1], [2, 2]], [1.0, 1.0]),
        ShapeError,
        r"RigidConstraint\.pairs: invalid pair in \[\[0, 1\], \[2, 2\]\]",
    ),
    case(
        "rigid-negative-index",
        lambda: RigidConstraint([[0, -1]], [1.0]),
        ShapeError,
        r"RigidConstraint\.pairs: invalid pair",
    ),
    case(
        "rigid-float-pairs",
        lambda: RigidConstraint([[0.0, 1.0]], [1.0]),
        ShapeError,
        r"RigidConstraint\.pairs: expected integer pairs \(E, 2\)",
    ),
    case(
        "rigid-no-pairs",
        lambda: RigidConstraint(np.zeros((0, 2), dtype=int), []),
        ShapeError,
        r"RigidConstraint\.pairs: expected integer pairs \(E, 2\), got shape \(0, 2\)",
    ),
    case(
        "rigid-length-0",
        lambda: RigidConstraint([[0, 1], [1, 2]], [1.0, 0.0]),
        ShapeError,
        r"RigidConstraint\.lengths: must be positive, got \[1\.0, 0\.0\]",
    ),
    case(
        "rigid-lengths-count",
        lambda: RigidConstraint([[0, 1]], [1.0, 2.0]),
        ShapeError,
        r"RigidConstraint\.lengths: expected shape \(1\), got \(2,\)",
    ),
    case(
        "rigid-lengths-nan",
        lambda: RigidConstraint([[0, 1]], [np.nan]),
        NonFiniteError,
        r"RigidConstraint\.lengths: holds 1 non-finite",
    ),
    case(
        "rigid-from-positions-pos-shape",
        lambda: RigidConstraint.from_positions(np.zeros((3, 3))),
        ShapeError,
        r"RigidConstraint\.from_positions\.pos: expected shape \(\*, 2\), got \(3, 3\)",
    ),
    case(
        "rigid-from-positions-pair-out-of-range",
        lambda: RigidConstraint.from_positions(POS[0], [(0, 5)]),
        ShapeError,
        r"RigidConstraint\.from_positions\.pairs: robot indices must lie in \[0, 4\)",
    ),
    case(
        "rigid-from-positions-pairs-1d",
        lambda: RigidConstraint.from_positions(POS[0], [0, 1]),
        ShapeError,
        r"RigidConstraint\.from_positions\.pairs: expected integer pairs \(E, 2\), "
        r"got shape \(2,\)",
    ),
    case(
        "rigid-from-positions-coincident",
        lambda: RigidConstraint.from_positions(np.zeros((2, 2))),
        ShapeError,
        r"RigidConstraint\.lengths: must be positive",
    ),
    case(
        "relative-same-robot",
        lambda: RelativePositionConstraint(1, 1, [1.0, 0.0]),
        ShapeError,
        r"RelativePositionConstraint: i and j must differ, got 1",
    ),
    case(
        "relative-offset-shape",
        lambda: RelativePositionConstraint(0, 1, [1.0]),
        ShapeError,
        r"RelativePositionConstraint\.offset: expected shape \(2\), got \(1,\)",
    ),
    case(
        "pin-point-nan",
        lambda: PinConstraint(0, [np.nan, 0.0]),
        NonFiniteError,
        r"PinConstraint\.point: holds 1 non-finite",
    ),
    case(
        "pin-robot-negative",
        lambda: PinConstraint(-1, [0.0, 0.0]),
        ShapeError,
        r"PinConstraint\.robot: expected a non-negative robot index",
    ),
    case(
        "line-direction-zero",
        lambda: LineConstraint(0, [0.0, 0.0], [0.0, 0.0]),
        ShapeError,
        r"LineConstraint\.direction: must be non-zero",
    ),
    case(
        "line-point-shape",
        lambda: LineConstraint(0, [0.0], [1.0, 0.0]),
        ShapeError,
        r"LineConstraint\.point: expected shape \(2\), got \(1,\)",
    ),
    case(
        "no-slip-robot-negative",
        lambda: NoSlipConstraint(-2),
        ShapeError,
        r"NoSlipConstraint\.robot: expected a non-negative robot index, got -2",
    ),
    case(
        "pursuit-same-robot",
        lambda: PursuitConstraint(1, 1),
        ShapeError,
        r"PursuitConstraint: follower and target must differ, got 1",
    ),
    case(
        "towing-same-robot",
        lambda: TowingConstraint(0, 0),
        ShapeError,
        r"TowingConstraint: follower and target must differ, got 0",
    ),
    case(
        "towing-robot-negative",
        lambda: TowingConstraint(0, -1),
        ShapeError,
        r"TowingConstraint\.target: expected a non-negative robot index",
    ),
    case(
        "equal-speed-same-robot",
        lambda: EqualSpeedConstraint(3, 3),
        ShapeError,
        r"EqualSpeedConstraint: i and j must differ, got 3",
    ),
    case(
        "parallel-same-robot",
        lambda: ParallelHeadingConstraint(2, 2),
        ShapeError,
        r"ParallelHeadingConstraint: i and j must differ, got 2",
    ),
]


@pytest.mark.parametrize("fn, exc, match", CONSTRAINT_CASES)
def test_constraint_bad_parameters(fn, exc, match):
    check_raises(fn, exc, match)


# ----------------------------------------------------------------------------- vehicles, params

ONES = np.ones(3)


def _spec(kind=(0, 1, 3), **kw):
    parts = dict(
        kind=np.asarray(kind),
        v_max=ONES,
        omega_max=ONES,
        wheel_speed_max=ONES,
        track_width=ONES,
        steer_max=0.5 * ONES,
        wheelbase=ONES,
    )
    parts.update(kw)
    return VehicleSpec(**parts)


VEHICLE_CASES = [
    case(
        "kind-float",
        lambda: _spec(kind=np.zeros(3)),
        ShapeError,
        r"VehicleSpec\.kind: expected an integer array \(N,\), got float64",
    ),
    case(
        "kind-2d",
        lambda: _spec(kind=np.zeros((3, 1), dtype=int)),
        ShapeError,
        r"VehicleSpec\.kind: expected an integer array \(N,\), got int64 \(3, 1\)",
    ),
    case(
        "kind-unknown",
        lambda: _spec(kind=(0, 9, 1)),
        ShapeError,
        r"VehicleSpec\.kind: unknown kind 9 for robot 1",
    ),
    case(
        "v-max-zero",
        lambda: _spec(v_max=np.array([1.0, 0.0, 1.0])),
        ShapeError,
        r"VehicleSpec\.v_max: robot 1 has .*0\.0.*every limit must be positive",
    ),
    case(
        "v-max-nan",
        lambda: VehicleSpec.uniform(3, v_max=np.nan),
        ShapeError,
        r"VehicleSpec\.v_max: robot 0 has .*nan",
    ),
    case(
        "omega-max-negative",
        lambda: _spec(omega_max=np.array([1.0, 1.0, -1.0])),
        ShapeError,
        r"VehicleSpec\.omega_max: robot 2 has .*-1\.0",
    ),
    case(
        "track-width-zero",
        lambda: VehicleSpec.uniform(2, track_width=0.0),
        ShapeError,
        r"VehicleSpec\.track_width: robot 0",
    ),
    case(
        "car-steer-too-large",
        lambda: VehicleSpec.uniform(2, CAR, steer_max=2.0),
        ShapeError,
        r"VehicleSpec\.steer_max: must be below pi/2 for car-like robots",
    ),
]


@pytest.mark.parametrize("fn, exc, match", VEHICLE_CASES)
def test_vehicle_spec_bad_input(fn, exc, match):
    check_raises(fn, exc, match)


def test_vehicle_spec_accepts_infinite_limits():
    spec = VehicleSpec.uniform(3, v_max=np.inf, omega_max=np.inf)
    assert np.all(np.isinf(spec.v_max))


def test_vehicle_spec_limit_of_wrong_length():
    check_raises(lambda: _spec(v_max=np.ones(4)), ShapeError, r"VehicleSpec\.v_max: expected a scalar or shape \(3,\)")


PARAM_CASES = [
    case(
        f"{name}={value!r}",
        lambda name=name, value=value: LawParams(**{name: value}),
        ShapeError,
        rf"LawParams\.{name}: must be {problem}",
    )
    for name, value, problem in [
        ("dt", 0.0, "a positive finite number"),
        ("dt", -0.1, "a positive finite number"),
        ("dt", np.nan, "a positive finite number"),
        ("dt", np.inf, "a positive finite number"),
        ("dt", "0.1", "a positive finite number"),
        ("tau", 0.0, "a positive finite number"),
        ("mu_floor", -1.0, "a positive finite number"),
        ("projection_tol", 0.0, "a positive finite number"),
        ("gauss_newton_tol", np.inf, "a positive finite number"),
        ("rank_tol", -1e-9, "a positive finite number"),
        ("substeps", 0, "an integer >= 1"),
        ("substeps", 1.5, "an integer >= 1"),
        ("projection_max_iter", 0, "an integer >= 1"),
        ("gauss_newton_iters", -1, "an integer >= 1"),
    ]
] + [
    case(
        "integrator",
        lambda: LawParams(integrator="rk2"),
        ShapeError,
        r"LawParams\.integrator: expected 'euler' or 'rk4', got 'rk2'",
    ),
]


@pytest.mark.parametrize("fn, exc, match", PARAM_CASES)
def test_law_params_bad_input(fn, exc, match):
    check_raises(fn, exc, match)


# ----------------------------------------------------------------------------- infeasible sets


def _triangle(lengths):
    return FormationModel(
        np.ones(3), holonomic=(RigidConstraint([[0, 1], [1, 2], [0, 2]], lengths),)
    )


def _start(seed: int, n: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(2, n, 2))


INFEASIBLE_CASES = [
    case(
        "triangle-inequality",
        lambda: _triangle([1.0, 1.0, 5.0]).feasible_start(_start(3, 3)),
        InfeasibleConstraintsError,
        r"holonomic constraints cannot all hold near the start configuration.*RigidConstraint",
    ),
    case(
        "disjoint-circles",
        lambda: FormationModel(
            np.ones(2),
            holonomic=(CircleConstraint(0, [0.0, 0.0], 1.0), CircleConstraint(0, [5.0, 0.0], 1.0)),
        ).feasible_start(_start(4, 2)),
        InfeasibleConstraintsError,
        r"cannot all hold.*CircleConstraint\(robots=\[0\]\)",
    ),
    case(
        "two-pins-one-robot",
        lambda: FormationModel(
            np.ones(2), holonomic=(PinConstraint(1, [0.0, 0.0]), PinConstraint(1, [1.0, 0.0]))
        ).feasible_start(_start(5, 2)),
        InfeasibleConstraintsError,
        r"cannot all hold.*PinConstraint\(robots=\[1\]\)",
    ),
    case(
        "bar-between-far-pins",
        lambda: FormationModel(
            np.ones(2),
            holonomic=(
                PinConstraint(0, [0.0, 0.0]),
                PinConstraint(1, [3.0, 0.0]),
                DistanceConstraint(0, 1, 1.0),
            ),
        ).feasible_start(_start(6, 2)),
        InfeasibleConstraintsError,
        r"cannot all hold.*max \|c\|",
    ),
    case(
        "parallel-lines",
        lambda: FormationModel(
            np.ones(1),
            holonomic=(
                LineConstraint(0, [0.0, 0.0], [1.0, 0.0]),
                LineConstraint(0, [0.0, 1.0], [1.0, 0.0]),
            ),
        ).feasible_start(_start(7, 1)),
        InfeasibleConstraintsError,
        r"cannot all hold.*LineConstraint",
    ),
]


@pytest.mark.parametrize("fn, exc, match", INFEASIBLE_CASES)
def test_infeasible_constraint_sets(fn, exc, match):
    check_raises(fn, exc, match)


@pytest.mark.parametrize(
    "model, n",
    [
        pytest.param(_triangle([1.0, 1.0, 1.5]), 3, id="triangle"),
        pytest.param(
            FormationModel(
                np.ones(2),
                holonomic=(
                    CircleConstraint(0, [0.0, 0.0], 1.0),
                    CircleConstraint(0, [1.5, 0.0], 1.0),
                ),
            ),
            2,
            id="intersecting-circles",
        ),
        pytest.param(
            FormationModel(
                np.ones(2),
                holonomic=(PinConstraint(0, [0.0, 0.0]), DistanceConstraint(0, 1, 1.0)),
            ),
            2,
            id="pin-and-bar",
        ),
    ],
)
def test_feasible_constraint_sets_are_accepted(model, n):
    """Positive controls: consistent sets project onto c(X) = 0 without raising."""
    pos = model.feasible_start(_start(8, n))
    for con in model.holonomic:
        np.testing.assert_allclose(con.residual(pos), 0.0, atol=1e-9)
