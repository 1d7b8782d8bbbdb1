"""Central finite-difference checks of every field term (DESIGN §3, CONVENTIONS "Tests").

Each term's analytic gradient is checked against central differences of its value and
its exact Hessian against central differences of its gradient, in float64, on random
batched configurations (fixed seeds). The obstacle term is differentiated as the true
composite function: the synthetic :class:`ObstacleGeometry` (analytic circles, a flat
wall, a sharp corner) is recomputed at every perturbed point, exactly as the world layer
would refill it from pymunk. Time-dependent goals also get ``grad_t`` = ∂g/∂t checked by
differences in time.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from formation_env.law import (
    CentroidGoal,
    CirclePath,
    DisplacementFormation,
    DistanceFormation,
    FieldContext,
    FieldEval,
    FieldTerm,
    GoalAttraction,
    ObstacleGeometry,
    ObstacleRepulsion,
    PolylinePath,
    RobotRepulsion,
    StaticTarget,
    UniformField,
    evaluate_fields,
    firas,
)

STEP = 1e-6  # central-difference step (positions and times are O(1))
RTOL = 1e-6  # relative to the local scale (per robot for gradients, per row for Hessians)
B, N = 6, 4

CtxFn = Callable[[np.ndarray], FieldContext]


# ----------------------------------------------------------------------------- FD helpers


def fd_jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = STEP):
    """Central differences of ``fun`` (B, *x.shape[1:]) -> (B, m) or (B,): (B, m, n) or (B, n).

    Every env is perturbed at once along the same coordinate, so any coupling between envs
    of the batch would also show up as a mismatch.
    """
    b = x.shape[0]
    flat = x.reshape(b, -1)
    cols = []
    for k in range(flat.shape[1]):
        xp, xm = flat.copy(), flat.copy()
        xp[:, k] += h
        xm[:, k] -= h
        fp = np.asarray(fun(xp.reshape(x.shape)))
        fm = np.asarray(fun(xm.reshape(x.shape)))
        cols.append((fp - fm) / (2.0 * h))
    return np.stack(cols, axis=-1)


def assert_fd_close(analytic, fd, *, atol, what: str, rtol: float = RTOL) -> None:
    """|analytic − fd| ≤ rtol·scale + atol, scale = max |·| over the last axis (a robot, a row).

    ``atol`` is (B,) (one absolute floor per env, for the round-off of the differenced
    quantity) or a scalar.
    """
    analytic, fd = np.asarray(analytic), np.asarray(fd)
    assert analytic.shape == fd.shape, (what, analytic.shape, fd.shape)
    assert np.all(np.isfinite(analytic)), f"{what}: analytic values not finite"
    scale = np.maximum(np.abs(analytic), np.abs(fd)).max(axis=-1, keepdims=True)
    atol = np.asarray(atol, dtype=np.float64)
    if atol.ndim == 1:
        atol = atol.reshape((-1,) + (1,) * (analytic.ndim - 1))
    err = np.abs(analytic - fd)
    bad = err > rtol * scale + atol
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise AssertionError(
            f"{what}: {int(bad.sum())} entries off; first at {idx}: analytic {analytic[idx]!r}, "
            f"finite difference {fd[idx]!r}, scale {np.broadcast_to(scale, bad.shape)[idx]!r}"
        )


def static_ctx(t: np.ndarray) -> CtxFn:
    return lambda pos: FieldContext(t)


def check_term(term: FieldTerm, pos: np.ndarray, ctx_fn: CtxFn) -> FieldEval:
    """Shapes, finiteness, symmetric Hessian, FD of value vs grad and of grad vs Hessian."""
    b, n_rob = pos.shape[:2]
    n = 2 * n_rob
    ev = term.evaluate(pos, ctx_fn(pos))
    assert ev.value.shape == (b,)
    assert ev.grad.shape == (b, n)
    assert ev.hess.shape == (b, n, n)
    for name in ("value", "grad", "hess"):
        assert np.all(np.isfinite(getattr(ev, name))), name
    hscale = max(1.0, float(np.max(np.abs(ev.hess))))
    np.testing.assert_allclose(ev.hess, ev.hess.transpose(0, 2, 1), rtol=0, atol=1e-12 * hscale)

    def value(p):
        return term.evaluate(p, ctx_fn(p)).value

    def grad(p):
        return term.evaluate(p, ctx_fn(p)).grad

    # round-off of a central difference is ~ eps·|f|/h: floors scaled by the differenced quantity
    g_fd = fd_jacobian(value, pos)
    atol_g = 1e-8 * np.maximum(1.0, np.abs(ev.value))
    assert_fd_close(
        ev.grad.reshape(b, n_rob, 2),
        g_fd.reshape(b, n_rob, 2),
        atol=atol_g,
        what=f"{type(term).__name__} gradient",
    )
    h_fd = fd_jacobian(grad, pos)
    atol_h = 1e-8 * np.maximum(1.0, np.abs(ev.grad).max(axis=1))
    assert_fd_close(ev.hess, h_fd, atol=atol_h, what=f"{type(term).__name__} Hessian")
    return ev


def check_grad_t(term: FieldTerm, pos: np.ndarray, t: np.ndarray) -> np.ndarray:
    """grad_t against central differences of grad in time (None must mean ∂g/∂t = 0)."""
    ev = term.evaluate(pos, FieldContext(t))
    fd = (
        term.evaluate(pos, FieldContext(t + STEP)).grad
        - term.evaluate(pos, FieldContext(t - STEP)).grad
    ) / (2.0 * STEP)
    gt = np.zeros_like(ev.grad) if ev.grad_t is None else ev.grad_t
    assert gt.shape == ev.grad.shape
    b, n = gt.shape
    atol = 1e-8 * np.maximum(1.0, np.abs(ev.grad).max(axis=1))
    assert_fd_close(gt.reshape(b, n // 2, 2), fd.reshape(b, n // 2, 2), atol=atol, what="grad_t")
    return gt


def random_pos(seed: int, b: int = B, n: int = N, spread: float = 2.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-spread, spread, size=(b, n, 2))


def far_from(values: np.ndarray, points, margin: float) -> bool:
    v = np.asarray(values, dtype=np.float64)[..., None]
    return bool(np.all(np.abs(v - np.asarray(points, dtype=np.float64)) > margin))


# ----------------------------------------------------------------------------- firas


ETA, D0, DMIN = 0.7, 1.5, 0.2


def _firas_reference(d: np.ndarray) -> np.ndarray:
    """Independent formula: ½η(1/d − 1/d0)² on [d_min, d0), its Taylor polynomial below, 0 above."""
    q = 1 / DMIN - 1 / D0
    p0 = 0.5 * ETA * q * q
    p1 = -ETA * q / DMIN**2
    p2 = ETA * (1 / DMIN**4 + 2 * q / DMIN**3)
    dd = d - DMIN
    taylor = p0 + p1 * dd + 0.5 * p2 * dd * dd
    with np.errstate(divide="ignore"):
        classic = 0.5 * ETA * (1 / d - 1 / D0) ** 2
    return np.where(d >= D0, 0.0, np.where(d < DMIN, taylor, classic))


def test_firas_derivatives_match_finite_differences_across_breakpoints():
    d = np.linspace(-0.4, 2.5, 3001)
    d = d[np.all(np.abs(d[:, None] - np.array([DMIN, D0])) > 1e-4, axis=1)]
    # the grid must cover all three pieces: Taylor (incl. negative clearance), FIRAS, zero
    assert np.any(d < 0) and np.any((d > DMIN) & (d < D0)) and np.any(d > D0)
    phi, dphi, ddphi = firas(d, ETA, D0, DMIN)
    assert phi.shape == dphi.shape == ddphi.shape == d.shape
    np.testing.assert_allclose(phi, _firas_reference(d), rtol=1e-12, atol=1e-14)
    pp, dp, _ = firas(d + STEP, ETA, D0, DMIN)
    pm, dm, _ = firas(d - STEP, ETA, D0, DMIN)
    fd1 = (pp - pm) / (2 * STEP)
    fd2 = (dp - dm) / (2 * STEP)
    np.testing.assert_allclose(dphi, fd1, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(ddphi, fd2, rtol=1e-7, atol=1e-6)
    # beyond d0 exactly zero; repulsive (φ' < 0) and convex inside
    assert np.all(phi[d > D0] == 0) and np.all(dphi[d > D0] == 0) and np.all(ddphi[d > D0] == 0)
    assert np.all(dphi[d < D0] < 0) and np.all(ddphi[d < D0] > 0)


def test_firas_continuity_at_breakpoints():
    eps = 1e-9
    lo, hi = (
        firas(np.array([DMIN - eps, D0 - eps]), ETA, D0, DMIN),
        firas(np.array([DMIN + eps, D0 + eps]), ETA, D0, DMIN),
    )
    # C2 at d_min (the Taylor extension matches value, slope and curvature)
    for k in range(3):
        np.testing.assert_allclose(lo[k][0], hi[k][0], rtol=1e-6)
    # C1 at d0 (value and slope vanish), curvature jumps from η/d0⁴ to 0
    assert abs(lo[0][1]) < 1e-15 and abs(lo[1][1]) < 1e-6
    np.testing.assert_allclose(lo[2][1], ETA / D0**4, rtol=1e-6)
    assert hi[0][1] == hi[1][1] == hi[2][1] == 0.0


def test_firas_broadcasts_array_parameters():
    d = np.array([0.05, 0.5, 1.2, 3.0])
    eta = np.array([1.0, 2.0, 0.5, 1.0])
    d0 = np.array([1.0, 1.0, 2.0, 2.0])
    phi, _, _ = firas(d, eta, d0, 0.1)
    for k in range(4):
        np.testing.assert_allclose(phi[k], firas(d[k : k + 1], eta[k], d0[k], 0.1)[0][0])


# ----------------------------------------------------------------------------- goal attraction


def test_goal_attraction_quadratic_weights_batched_offsets():
    rng = np.random.default_rng(1)
    pos = random_pos(2)
    offsets = rng.normal(size=(B, N, 2))
    weights = np.array([1.0, 0.0, 2.5, 0.3])
    target = StaticTarget(rng.normal(size=(B, 2)))
    term = GoalAttraction(1.7, target, offsets, weights=weights)
    ctx = static_ctx(np.zeros(B))
    ev = check_term(term, pos, ctx)
    # independent value: Σ_i w_i k ½|x_i − p − o_i|²
    e = pos - target.point[:, None, :] - offsets
    np.testing.assert_allclose(ev.value, 1.7 * 0.5 * np.einsum("n,bnd->b", weights, e * e))
    # a robot with weight 0 feels nothing
    assert np.all(ev.grad.reshape(B, N, 2)[:, 1] == 0)
    assert ev.grad_t is None


def test_goal_attraction_huber_both_regions():
    rng = np.random.default_rng(3)
    radius = 0.8
    target = StaticTarget(np.array([0.3, -0.2]))
    offsets = rng.normal(scale=0.5, size=(N, 2))
    pos = random_pos(4, spread=1.5)
    e = np.linalg.norm(pos - target.point - offsets, axis=-1)
    # keep off the Huber knee |e| = r, where the Hessian is discontinuous
    pos = np.where((np.abs(e - radius) < 1e-3)[..., None], pos + 0.01, pos)
    e = np.linalg.norm(pos - target.point - offsets, axis=-1)
    assert np.any(e < radius) and np.any(e > radius)
    term = GoalAttraction(
        2.0, target, offsets, weights=rng.uniform(0.2, 2.0, N), huber_radius=radius
    )
    ev = check_term(term, pos, static_ctx(np.zeros(B)))
    # independent value: ½|e|² inside the radius, r(|e| − r/2) outside (C¹ at the knee)
    rho = np.where(e > radius, radius * (e - 0.5 * radius), 0.5 * e * e)
    np.testing.assert_allclose(ev.value, 2.0 * np.sum(term.weights * rho, axis=-1), rtol=1e-12)
    # outside the radius the pull has constant magnitude k w r
    g = np.linalg.norm(ev.grad.reshape(B, N, 2), axis=-1)
    np.testing.assert_allclose(
        g[e > radius], (2.0 * term.weights * radius * np.ones((B, 1)))[e > radius]
    )


def _polyline(loop: bool) -> PolylinePath:
    return PolylinePath(
        np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.5], [-1.0, 2.0]]),
        speed=0.7,
        loop=loop,
        start_time=0.5,
    )


def _polyline_kinks(path: PolylinePath, t_max: float) -> np.ndarray:
    """Times at which the target's velocity jumps (start, waypoints, end, loop wrap)."""
    pts = np.vstack([path.waypoints, path.waypoints[:1]]) if path.loop else path.waypoints
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    period = cum[-1] / path.speed
    kinks = [path.start_time + c / path.speed for c in cum]
    if path.loop:
        reps = int(np.ceil(t_max / period)) + 1
        kinks = [k + r * period for k in kinks for r in range(reps)]
    return np.array(kinks)


@pytest.mark.parametrize(
    "target",
    [
        pytest.param(_polyline(False), id="polyline"),
        pytest.param(_polyline(True), id="polyline-loop"),
        pytest.param(
            CirclePath(np.array([0.5, -0.5]), 1.3, angular_speed=0.9, phase=0.4), id="circle"
        ),
    ],
)
@pytest.mark.parametrize("huber", [None, 0.6], ids=["quadratic", "huber"])
def test_goal_attraction_moving_target(target, huber):
    rng = np.random.default_rng(5)
    b = 12
    t_max = 20.0
    # include times before start_time (target not yet moving) and past the end of the path
    t = np.concatenate([[0.1, 0.3], rng.uniform(0.0, t_max, size=b - 2)])
    if isinstance(target, PolylinePath):
        kinks = _polyline_kinks(target, t_max)
        t = np.array([ti if far_from(ti, kinks, 1e-3) else ti + 0.01 for ti in t])
        assert far_from(t, kinks, 1e-4)
        assert np.any(t < target.start_time)
    offsets = rng.normal(scale=0.4, size=(b, N, 2))
    pos = target.position(t)[:, None, :] + offsets + rng.normal(scale=0.8, size=(b, N, 2))
    if huber is not None:
        e = np.linalg.norm(pos - target.position(t)[:, None, :] - offsets, axis=-1)
        pos = np.where((np.abs(e - huber) < 1e-3)[..., None], pos + 0.01, pos)
    term = GoalAttraction(
        1.3, target, offsets, weights=rng.uniform(0.1, 2.0, N), huber_radius=huber
    )
    check_term(term, pos, static_ctx(t))
    gt = check_grad_t(term, pos, t)
    assert np.any(np.abs(gt) > 1e-3), "the goal should be moving for some envs"


def test_goal_attraction_static_target_has_no_time_derivative():
    pos = random_pos(6)
    term = GoalAttraction(1.0, StaticTarget([1.0, 2.0]), np.zeros((N, 2)))
    assert term.evaluate(pos, FieldContext(np.zeros(B))).grad_t is None
    check_grad_t(term, pos, np.linspace(0, 3, B))


def test_polyline_target_is_still_before_start_and_after_end():
    path = _polyline(False)
    t = np.array([0.0, 0.2, 0.49, 100.0])
    np.testing.assert_allclose(path.position(t[:3]), np.zeros((3, 2)))
    np.testing.assert_allclose(path.position(t[3:]), [[-1.0, 2.0]])
    # velocity must agree with the (still) position: zero before start_time and after the end
    np.testing.assert_array_equal(path.velocity(t), np.zeros((4, 2)))
    # while moving, speed is the path speed
    np.testing.assert_allclose(np.linalg.norm(path.velocity(np.array([1.0, 4.0])), axis=1), 0.7)


# ----------------------------------------------------------------------------- centroid goal


@pytest.mark.parametrize("huber", [None, 0.5], ids=["quadratic", "huber"])
@pytest.mark.parametrize(
    "target",
    [
        pytest.param(StaticTarget(np.array([0.2, 0.1])), id="static"),
        pytest.param(CirclePath(np.array([0.0, 0.0]), 1.0, angular_speed=-1.4), id="circle"),
        pytest.param(_polyline(True), id="polyline-loop"),
    ],
)
def test_centroid_goal(target, huber):
    rng = np.random.default_rng(7)
    b = 8
    mass = rng.uniform(0.5, 3.0, N)
    t = rng.uniform(0.0, 15.0, b)
    if isinstance(target, PolylinePath):
        kinks = _polyline_kinks(target, 16.0)
        t = np.array([ti if far_from(ti, kinks, 1e-3) else ti + 0.01 for ti in t])
    pos = target.position(t)[:, None, :] + rng.normal(scale=0.9, size=(b, N, 2))
    c = np.einsum("n,bnd->bd", mass / mass.sum(), pos)
    if huber is not None:
        e = np.linalg.norm(c - target.position(t), axis=-1)
        pos = np.where((np.abs(e - huber) < 1e-3)[:, None, None], pos + 0.01, pos)
        c = np.einsum("n,bnd->bd", mass / mass.sum(), pos)
        e = np.linalg.norm(c - target.position(t), axis=-1)
        assert np.any(e < huber) and np.any(e > huber)
    term = CentroidGoal(2.2, target, mass, huber_radius=huber)
    ev = check_term(term, pos, static_ctx(t))
    if huber is None:
        np.testing.assert_allclose(ev.value, 1.1 * np.sum((c - target.position(t)) ** 2, -1))
    # the pull on each robot is proportional to its mass
    g = ev.grad.reshape(b, N, 2)
    np.testing.assert_allclose(g / mass[:, None], np.broadcast_to(g[:, :1] / mass[0], g.shape))
    check_grad_t(term, pos, t)


# ----------------------------------------------------------------------------- obstacles


class Scene:
    """Analytic obstacles: the exact distance, unit normal and curvature radius ρ per shape."""

    def __init__(self, shapes: list[tuple]):
        self.shapes = shapes

    def geometry(self, pos: np.ndarray, mask: np.ndarray | None = None) -> ObstacleGeometry:
        b, n_rob = pos.shape[:2]
        k = len(self.shapes)
        dist = np.zeros((b, n_rob, k))
        normal = np.zeros((b, n_rob, k, 2))
        rho = np.zeros((b, n_rob, k))
        for s, shape in enumerate(self.shapes):
            kind = shape[0]
            if kind == "circle":  # disc of radius R: centre of curvature = its centre
                _, c, r = shape
                e = pos - c
                norm = np.linalg.norm(e, axis=-1)
                dist[..., s] = norm - r
                normal[..., s, :] = e / norm[..., None]
                rho[..., s] = norm
            elif kind == "wall":  # half-plane n·x ≤ off, flat face: ρ = ∞
                _, nrm, off = shape
                dist[..., s] = pos @ nrm - off
                normal[..., s, :] = nrm
                rho[..., s] = np.inf
            elif kind == "corner":  # sharp vertex: distance and ρ are the distance to it
                _, p = shape
                e = pos - p
                norm = np.linalg.norm(e, axis=-1)
                dist[..., s] = norm
                normal[..., s, :] = e / norm[..., None]
                rho[..., s] = norm
            else:  # pragma: no cover
                raise ValueError(kind)
        if mask is None:
            mask = np.ones((b, n_rob, k), dtype=bool)
        return ObstacleGeometry(dist, normal, rho, mask)

    def place(self, rng, shape_idx: int, clearance: float, radius: float) -> np.ndarray:
        """A robot centre at the given clearance from one shape."""
        shape = self.shapes[shape_idx]
        ang = rng.uniform(0, 2 * np.pi)
        u = np.array([np.cos(ang), np.sin(ang)])
        if shape[0] == "circle":
            return shape[1] + (shape[2] + radius + clearance) * u
        if shape[0] == "corner":
            return shape[1] + (radius + clearance) * u
        nrm, off = shape[1], shape[2]
        tangent = np.array([-nrm[1], nrm[0]])
        return nrm * (off + radius + clearance) + rng.uniform(-2, 2) * tangent


OBS_ETA, OBS_D0, OBS_DMIN = 0.5, 1.0, 0.1

SCENES = {
    "circles": Scene(
        [("circle", np.array([0.0, 0.0]), 0.7), ("circle", np.array([2.5, 0.5]), 0.4)]
    ),
    "wall": Scene([("wall", np.array([0.6, 0.8]), -1.0)]),
    "corner": Scene([("corner", np.array([0.5, -0.3]))]),
    "mixed": Scene(
        [
            ("circle", np.array([0.0, 0.0]), 0.5),
            ("wall", np.array([0.0, -1.0]), 1.5),
            ("corner", np.array([1.6, 0.2])),
        ]
    ),
}


def _obstacle_config(scene: Scene, radius: np.ndarray, seed: int, b: int = 10):
    """Robots placed at clearances in three bands: below min_clearance (incl. < 0), inside d0,
    beyond d0 — kept away from the breakpoints and from the centres of curvature."""
    rng = np.random.default_rng(seed)
    bands = [(-0.05, OBS_DMIN - 0.01), (OBS_DMIN + 0.01, OBS_D0 - 0.01), (OBS_D0 + 0.01, 1.6)]
    pos = np.zeros((b, len(radius), 2))
    for bi in range(b):
        for i, r in enumerate(radius):
            for _ in range(1000):
                band = bands[(bi + i) % 3]
                p = scene.place(rng, rng.integers(len(scene.shapes)), rng.uniform(*band), r)
                geo = scene.geometry(p[None, None, :])
                clear = geo.distance[0, 0] - r
                centre_ok = np.all(geo.rho[0, 0] > 0.05)
                if centre_ok and far_from(clear, [OBS_DMIN, OBS_D0], 1e-3):
                    pos[bi, i] = p
                    break
            else:  # pragma: no cover
                raise RuntimeError("could not place a robot")
    return pos


@pytest.mark.parametrize("scene_name", list(SCENES))
def test_obstacle_repulsion_composite(scene_name):
    scene = SCENES[scene_name]
    radius = np.array([0.2, 0.1, 0.3, 0.15])
    pos = _obstacle_config(scene, radius, seed=11)
    term = ObstacleRepulsion(OBS_ETA, OBS_D0, radius, min_clearance=OBS_DMIN)

    def ctx(p):
        return FieldContext(np.zeros(p.shape[0]), scene.geometry(p))

    clear = scene.geometry(pos).distance - radius[None, :, None]
    # every regime is exercised: Taylor extension (incl. overlap), FIRAS, out of range
    assert np.any(clear < 0) and np.any(clear < OBS_DMIN)
    assert np.any((clear > OBS_DMIN) & (clear < OBS_D0)) and np.any(clear > OBS_D0)
    ev = check_term(term, pos, ctx)
    # independent value: Σ firas(clearance)
    np.testing.assert_allclose(
        ev.value, firas(clear, OBS_ETA, OBS_D0, OBS_DMIN)[0].sum(axis=(1, 2)), rtol=1e-12
    )
    # robots with every clearance beyond d0 feel nothing
    far = np.all(clear > OBS_D0, axis=2)
    g = ev.grad.reshape(pos.shape)
    assert np.all(g[far] == 0)
    # repulsion pushes away: the gradient points into the obstacle (−g along +normal)
    geo = scene.geometry(pos)
    if len(scene.shapes) == 1:
        along = np.einsum("bnd,bnd->bn", g, geo.normal[:, :, 0])
        assert np.all(along[~far] < 0)


def test_obstacle_repulsion_ignores_masked_entries():
    scene = SCENES["mixed"]
    radius = np.array([0.2, 0.1, 0.3, 0.15])
    pos = _obstacle_config(scene, radius, seed=12, b=6)
    mask = np.random.default_rng(13).random((6, N, 3)) < 0.6
    term = ObstacleRepulsion(OBS_ETA, OBS_D0, radius, min_clearance=OBS_DMIN)

    def ctx(p):
        return FieldContext(np.zeros(p.shape[0]), scene.geometry(p, mask))

    ev = check_term(term, pos, ctx)
    # same as evaluating with the masked shapes pushed far away
    geo = scene.geometry(pos, mask)
    far = ObstacleGeometry(
        np.where(mask, geo.distance, 50.0), geo.normal, geo.rho, np.ones_like(mask)
    )
    ref = term.evaluate(pos, FieldContext(np.zeros(6), far))
    np.testing.assert_allclose(ev.value, ref.value, rtol=1e-12)
    np.testing.assert_allclose(ev.grad, ref.grad, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ev.hess, ref.hess, rtol=1e-12, atol=1e-12)


def test_obstacle_repulsion_without_geometry_is_zero():
    term = ObstacleRepulsion(OBS_ETA, OBS_D0, np.full(N, 0.2), min_clearance=OBS_DMIN)
    pos = random_pos(14)
    for geo in (None, ObstacleGeometry.empty(B, N)):
        ev = term.evaluate(pos, FieldContext(np.zeros(B), geo))
        assert np.all(ev.value == 0) and np.all(ev.grad == 0) and np.all(ev.hess == 0)


# ----------------------------------------------------------------------------- uniform field


def test_uniform_field():
    rng = np.random.default_rng(15)
    force = rng.normal(size=(B, 2))
    weights = rng.uniform(0.5, 2.0, N)
    term = UniformField(force, weights)
    pos = random_pos(16)
    ev = check_term(term, pos, static_ctx(np.zeros(B)))
    np.testing.assert_allclose(ev.value, -np.einsum("n,bnd,bd->b", weights, pos, force))
    assert np.all(ev.hess == 0)
    # the field's force −g on robot i is w_i f
    np.testing.assert_allclose(-ev.grad.reshape(B, N, 2), weights[None, :, None] * force[:, None])


# ----------------------------------------------------------------------------- formations


EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [0, 2]])


@pytest.mark.parametrize("batched", [False, True], ids=["shared", "batched"])
def test_displacement_formation(batched):
    rng = np.random.default_rng(17)
    e = len(EDGES)
    if batched:
        offsets = rng.normal(size=(B, e, 2))
        weights = rng.uniform(0.1, 3.0, size=(B, e))
        scale = rng.uniform(0.5, 2.0, B)
        rotation = rng.uniform(-np.pi, np.pi, B)
    else:
        offsets, weights, scale, rotation = (
            rng.normal(size=(e, 2)),
            rng.uniform(0.1, 3, e),
            1.3,
            0.7,
        )
    term = DisplacementFormation(N, EDGES, offsets, weights=weights, scale=scale, rotation=rotation)
    pos = random_pos(18)
    ev = check_term(term, pos, static_ctx(np.zeros(B)))
    # independent value
    w = np.broadcast_to(weights, (B, e))
    s = np.broadcast_to(scale, (B,))
    a = np.broadcast_to(rotation, (B,))
    rot = np.stack(
        [np.stack([np.cos(a), -np.sin(a)], -1), np.stack([np.sin(a), np.cos(a)], -1)], -2
    )
    tgt = s[:, None, None] * np.einsum("bij,bej->bei", rot, np.broadcast_to(offsets, (B, e, 2)))
    r = pos[:, EDGES[:, 1]] - pos[:, EDGES[:, 0]] - tgt
    np.testing.assert_allclose(ev.value, 0.5 * np.sum(w * np.sum(r * r, -1), -1))
    # the Hessian is the weighted graph Laplacian ⊗ I2, whatever the configuration
    lap = np.zeros((B, N, N))
    for k, (i, j) in enumerate(EDGES):
        lap[:, i, i] += w[:, k]
        lap[:, j, j] += w[:, k]
        lap[:, i, j] -= w[:, k]
        lap[:, j, i] -= w[:, k]
    np.testing.assert_allclose(
        ev.hess, np.einsum("bij,kl->bikjl", lap, np.eye(2)).reshape(B, 2 * N, 2 * N)
    )
    # at the (scaled, rotated) formation the value and gradient vanish
    shape0 = np.zeros((B, N, 2))
    shape0[:, 1] = tgt[:, 0]
    shape0[:, 2] = shape0[:, 1] + tgt[:, 1]
    shape0[:, 3] = shape0[:, 2] + tgt[:, 2]
    consistent = DisplacementFormation(
        N, EDGES[:3], offsets[..., :3, :], scale=scale, rotation=rotation
    )
    at = consistent.evaluate(shape0 + 5.0, FieldContext(np.zeros(B)))
    np.testing.assert_allclose(at.value, 0, atol=1e-20)
    np.testing.assert_allclose(at.grad, 0, atol=1e-12)


@pytest.mark.parametrize("batched", [False, True], ids=["shared", "batched"])
def test_distance_formation(batched):
    rng = np.random.default_rng(19)
    e = len(EDGES)
    if batched:
        dist, weights = rng.uniform(0.5, 2.0, (B, e)), rng.uniform(0.1, 2.0, (B, e))
    else:
        dist, weights = rng.uniform(0.5, 2.0, e), rng.uniform(0.1, 2.0, e)
    term = DistanceFormation(N, EDGES, dist, weights=weights)
    pos = random_pos(20, spread=1.5)
    ev = check_term(term, pos, static_ctx(np.zeros(B)))
    q = (
        np.sum((pos[:, EDGES[:, 1]] - pos[:, EDGES[:, 0]]) ** 2, -1)
        - np.broadcast_to(dist, (B, e)) ** 2
    )
    np.testing.assert_allclose(
        ev.value, 0.25 * np.sum(np.broadcast_to(weights, (B, e)) * q * q, -1)
    )
    # rotation invariance of the value
    a = 0.9
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    ev_rot = term.evaluate(pos @ rot.T + 3.0, FieldContext(np.zeros(B)))
    np.testing.assert_allclose(ev_rot.value, ev.value, rtol=1e-10)


def _pair_config(radius: np.ndarray, seed: int, b: int = 10) -> np.ndarray:
    """Random teams whose pairwise clearances avoid the breakpoints and cover every regime."""
    rng = np.random.default_rng(seed)
    n = len(radius)
    ii, jj = np.triu_indices(n, 1)
    out = []
    while len(out) < b:
        p = rng.uniform(-1.2, 1.2, size=(n, 2))
        dist = np.linalg.norm(p[jj] - p[ii], axis=-1)
        clear = dist - radius[ii] - radius[jj]
        if np.all(dist > 0.05) and far_from(clear, [OBS_DMIN, OBS_D0], 1e-3):
            out.append(p)
    return np.array(out)


@pytest.mark.parametrize("pairs", [None, np.array([[0, 1], [2, 1], [3, 0]])], ids=["all", "some"])
def test_robot_repulsion(pairs):
    radius = np.array([0.2, 0.35, 0.1, 0.25])
    pos = _pair_config(radius, seed=21)
    term = RobotRepulsion(radius, OBS_ETA, OBS_D0, pairs=pairs, min_clearance=OBS_DMIN)
    ii, jj = term.pair_list[:, 0], term.pair_list[:, 1]
    clear = np.linalg.norm(pos[:, jj] - pos[:, ii], axis=-1) - radius[ii] - radius[jj]
    assert np.any(clear < OBS_DMIN) and np.any((clear > OBS_DMIN) & (clear < OBS_D0))
    assert np.any(clear > OBS_D0)
    ev = check_term(term, pos, static_ctx(np.zeros(len(pos))))
    np.testing.assert_allclose(
        ev.value, firas(clear, OBS_ETA, OBS_D0, OBS_DMIN)[0].sum(-1), rtol=1e-12
    )
    # an internal field: the total force on the team vanishes (translation invariance)
    g = ev.grad.reshape(pos.shape)
    np.testing.assert_allclose(g.sum(axis=1), 0, atol=1e-9 * max(1.0, np.abs(g).max()))


# ----------------------------------------------------------------------------- sums


def test_evaluate_fields_sums_terms():
    rng = np.random.default_rng(23)
    b = 8
    radius = np.array([0.2, 0.1, 0.3, 0.15])
    scene = SCENES["mixed"]
    pos = _obstacle_config(scene, radius, seed=24, b=b)
    t = rng.uniform(0, 5, b)
    terms = [
        GoalAttraction(
            1.0, CirclePath(np.zeros(2), 1.0, 0.8), rng.normal(size=(N, 2)), huber_radius=2.0
        ),
        CentroidGoal(0.5, _polyline(True), rng.uniform(1, 2, N)),
        ObstacleRepulsion(OBS_ETA, OBS_D0, radius, min_clearance=OBS_DMIN),
        UniformField(np.array([0.3, -0.1]), np.ones(N)),
        DisplacementFormation(N, EDGES, rng.normal(size=(len(EDGES), 2))),
        DistanceFormation(N, EDGES[:3], [1.0, 1.2, 0.8], weights=0.1),
        RobotRepulsion(radius, 0.2, 0.5, min_clearance=0.05),
    ]
    kinks = _polyline_kinks(terms[1].target, 6.0)
    t = np.array([ti if far_from(ti, kinks, 1e-3) else ti + 0.01 for ti in t])

    def ctx(p, tt=None):
        return FieldContext(t if tt is None else tt, scene.geometry(p))

    total = evaluate_fields(terms, pos, ctx(pos))
    parts = [term.evaluate(pos, ctx(pos)) for term in terms]
    np.testing.assert_allclose(total.value, sum(p.value for p in parts), rtol=1e-13)
    np.testing.assert_allclose(total.grad, sum(p.grad for p in parts), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(total.hess, sum(p.hess for p in parts), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(
        total.grad_t, parts[0].grad_t + parts[1].grad_t, rtol=1e-13, atol=1e-15
    )

    class Sum(FieldTerm):
        def evaluate(self, p, c):
            return evaluate_fields(terms, p, c)

    check_term(Sum(), pos, ctx)
    # ∂g/∂t of the sum by differences in time (geometry is static)
    fd = (
        evaluate_fields(terms, pos, ctx(pos, t + STEP)).grad
        - evaluate_fields(terms, pos, ctx(pos, t - STEP)).grad
    ) / (2 * STEP)
    assert_fd_close(total.grad_t, fd, atol=1e-8 * np.abs(total.grad).max(1), what="sum grad_t")


def test_evaluate_fields_empty_and_static():
    pos = random_pos(25)
    ev = evaluate_fields([], pos, FieldContext(np.zeros(B)))
    assert (
        ev.value.shape == (B,)
        and ev.grad.shape == (B, 2 * N)
        and ev.hess.shape == (B, 2 * N, 2 * N)
    )
    assert ev.grad_t is None and not np.any(ev.value) and not np.any(ev.hess)
    only_static = [UniformField(np.array([1.0, 0.0]), np.ones(N)), DistanceFormation(N, EDGES, 1.0)]
    assert evaluate_fields(only_static, pos, FieldContext(np.zeros(B))).grad_t is None
