"""Constraints (paper §3.2; DESIGN §5).

Holonomic constraints (eq. 15) are position-level equations c(X) = 0 whose Jacobian
Δ(X) = ∂c/∂X gives the velocity rows Δ(X) Ẋ = 0. Every ``c`` is written in units of
length (e.g. the circle of eq. 20 as (|x − c|² − R²)/(2R)), so residual tolerances are
distances and the rows of Δ are O(1).

Velocity-level constraints (eq. 17) are Δ'(X, θ, Ẋ) = 0. Linear (Pfaffian) ones give
rows A(X, θ) with A Ẋ = 0 (vehicle no-slip, towing, pursuit); nonlinear ones give a
residual r(X, Ẋ) and its Jacobian ∂r/∂Ẋ (equal speeds, parallel headings). All of
them are homogeneous in Ẋ, so scaling a velocity keeps them (DESIGN §4 step 6).

Arrays: ``pos`` (B, N, 2), ``heading`` (B, N), ``vel`` (B, N, 2); X = pos.reshape(B, 2N).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from formation_env.errors import ShapeError
from formation_env.law._checks import as_float_array, check_indices

__all__ = [
    "CircleConstraint",
    "CollinearConstraint",
    "DistanceConstraint",
    "EqualSpeedConstraint",
    "HolonomicConstraint",
    "LineConstraint",
    "NoSlipConstraint",
    "ParallelHeadingConstraint",
    "PinConstraint",
    "PursuitConstraint",
    "RelativePositionConstraint",
    "RigidConstraint",
    "TowingConstraint",
    "VelocityConstraint",
    "stack_holonomic",
]


def _keep(a: np.ndarray) -> np.ndarray:
    """A read-only copy: frozen constraints own their data (callers may edit theirs in place)."""
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


def _robot(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ShapeError(f"{name}: expected a non-negative robot index, got {value!r}")
    return int(value)


class HolonomicConstraint:
    """c(X) = 0 with c (B, k) in units of length and Jacobian Δ (B, k, 2N)."""

    robots: tuple[int, ...] = ()
    num_rows: int = 0
    kind: str = "holonomic"

    def residual(self, pos: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def hessian(self, pos: np.ndarray) -> np.ndarray:
        """∇²c_k (B, k, 2N, 2N), exact: the curvature of the constraint manifold (DESIGN §4
        step 3). Zero for linear constraints (pin, line, relative position)."""
        b, n_rob = pos.shape[:2]
        return np.zeros((b, self.num_rows, 2 * n_rob, 2 * n_rob))

    def weighted_hessian(self, pos: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Σ_k w_k ∇²c_k (B, 2N, 2N) for weights (B, k)."""
        return np.einsum("bk,bkmn->bmn", weights, self.hessian(pos))

    def check(self, num_robots: int) -> None:
        for r in self.robots:
            if r >= num_robots:
                raise ShapeError(
                    f"{self.describe()}: robot index {r} out of range for {num_robots} robots"
                )

    def describe(self) -> str:
        return f"{type(self).__name__}(robots={list(self.robots)})"


def _pair_blocks(b: int, n_rob: int, k: int, i: np.ndarray, j: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(B, k, 2N, 2N) with row r holding scale_r [[I, −I], [−I, I]] on robots (i_r, j_r): the
    Hessian of (|x_j − x_i|² − L²)/(2L) with scale = 1/L (the same for every pair distance)."""
    out = np.zeros((b, k, n_rob, 2, n_rob, 2))
    eye = np.eye(2)
    for r in range(k):
        p, q, c = int(i[r]), int(j[r]), float(scale[r])
        out[:, r, p, :, p, :] += c * eye
        out[:, r, q, :, q, :] += c * eye
        out[:, r, p, :, q, :] -= c * eye
        out[:, r, q, :, p, :] -= c * eye
    return out.reshape(b, k, 2 * n_rob, 2 * n_rob)


def _sparse_rows(
    b: int, n_rob: int, entries: list[tuple[int, int, np.ndarray]], k: int
) -> np.ndarray:
    """Build (B, k, 2N) from (row, robot, (B, 2) coefficients) triples."""
    out = np.zeros((b, k, n_rob, 2))
    for row, robot, coef in entries:
        out[:, row, robot, :] += coef
    return out.reshape(b, k, 2 * n_rob)


@dataclass(frozen=True)
class CircleConstraint(HolonomicConstraint):
    """Robot ``robot`` on the circle |x − center| = radius (paper eq. 20)."""

    robot: int
    center: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot", _robot("CircleConstraint.robot", self.robot))
        object.__setattr__(
            self, "center", _keep(as_float_array("CircleConstraint.center", self.center, (2,)))
        )
        if not np.isfinite(self.radius) or self.radius <= 0:
            raise ShapeError(f"CircleConstraint.radius: must be positive, got {self.radius}")
        object.__setattr__(self, "robots", (self.robot,))
        object.__setattr__(self, "num_rows", 1)

    def residual(self, pos: np.ndarray) -> np.ndarray:
        e = pos[:, self.robot] - self.center
        return ((np.sum(e * e, -1) - self.radius**2) / (2 * self.radius))[:, None]

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        e = pos[:, self.robot] - self.center
        return _sparse_rows(pos.shape[0], pos.shape[1], [(0, self.robot, e / self.radius)], 1)

    def hessian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        out = np.zeros((b, 1, 2 * n_rob, 2 * n_rob))
        k = 2 * self.robot
        out[:, 0, k : k + 2, k : k + 2] = np.eye(2) / self.radius  # ∇²c = I/R
        return out


@dataclass(frozen=True)
class DistanceConstraint(HolonomicConstraint):
    """Rigid bar |x_j − x_i| = length: c = (|x_j − x_i|² − L²)/(2L)."""

    i: int
    j: int
    length: float

    def __post_init__(self) -> None:
        i = _robot("DistanceConstraint.i", self.i)
        j = _robot("DistanceConstraint.j", self.j)
        if i == j:
            raise ShapeError(f"DistanceConstraint: i and j must differ, got {i}")
        if not np.isfinite(self.length) or self.length <= 0:
            raise ShapeError(f"DistanceConstraint.length: must be positive, got {self.length}")
        object.__setattr__(self, "robots", (i, j))
        object.__setattr__(self, "num_rows", 1)

    def residual(self, pos: np.ndarray) -> np.ndarray:
        e = pos[:, self.j] - pos[:, self.i]
        return ((np.sum(e * e, -1) - self.length**2) / (2 * self.length))[:, None]

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        e = (pos[:, self.j] - pos[:, self.i]) / self.length
        return _sparse_rows(pos.shape[0], pos.shape[1], [(0, self.j, e), (0, self.i, -e)], 1)

    def hessian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        idx = lambda v: np.array([v], dtype=np.intp)  # noqa: E731
        return _pair_blocks(b, n_rob, 1, idx(self.i), idx(self.j), np.array([1.0 / self.length]))


@dataclass(frozen=True)
class RigidConstraint(HolonomicConstraint):
    """A rigid formation: every listed pair keeps its distance (rows may be redundant)."""

    pairs: np.ndarray
    lengths: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.pairs)
        if (
            p.ndim != 2
            or p.shape[1] != 2
            or p.shape[0] == 0
            or not np.issubdtype(p.dtype, np.integer)
        ):
            raise ShapeError(
                f"RigidConstraint.pairs: expected integer pairs (E, 2), got shape {p.shape}"
            )
        if np.any(p < 0) or np.any(p[:, 0] == p[:, 1]):
            raise ShapeError(f"RigidConstraint.pairs: invalid pair in {p.tolist()}")
        lengths = as_float_array("RigidConstraint.lengths", self.lengths, (p.shape[0],))
        if np.any(lengths <= 0):
            raise ShapeError(f"RigidConstraint.lengths: must be positive, got {lengths.tolist()}")
        object.__setattr__(self, "pairs", p.astype(np.intp))
        object.__setattr__(self, "lengths", _keep(lengths))
        object.__setattr__(self, "robots", tuple(sorted(set(p.ravel().tolist()))))
        object.__setattr__(self, "num_rows", p.shape[0])

    @staticmethod
    def from_positions(
        pos: np.ndarray, pairs: Sequence[tuple[int, int]] | None = None
    ) -> RigidConstraint:
        """Rigid set keeping the current distances of ``pos`` (N, 2); all pairs by default."""
        pos = as_float_array("RigidConstraint.from_positions.pos", pos, (None, 2))
        if pairs is None:
            ii, jj = np.triu_indices(pos.shape[0], 1)
            p = np.stack([ii, jj], 1)
        else:
            p = np.asarray(pairs)
            if p.ndim != 2 or p.shape[1] != 2 or not np.issubdtype(p.dtype, np.integer):
                raise ShapeError(
                    f"RigidConstraint.from_positions.pairs: expected integer pairs (E, 2), "
                    f"got shape {p.shape}"
                )
            check_indices("RigidConstraint.from_positions.pairs", p, pos.shape[0])
        return RigidConstraint(p, np.linalg.norm(pos[p[:, 1]] - pos[p[:, 0]], axis=1))

    def residual(self, pos: np.ndarray) -> np.ndarray:
        e = pos[:, self.pairs[:, 1]] - pos[:, self.pairs[:, 0]]
        return (np.sum(e * e, -1) - self.lengths**2) / (2 * self.lengths)

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        k = self.num_rows
        e = (pos[:, self.pairs[:, 1]] - pos[:, self.pairs[:, 0]]) / self.lengths[:, None]
        out = np.zeros((b, k, n_rob, 2))
        rows = np.arange(k)
        out[:, rows, self.pairs[:, 1]] += e
        out[:, rows, self.pairs[:, 0]] -= e
        return out.reshape(b, k, 2 * n_rob)

    def hessian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        return _pair_blocks(b, n_rob, self.num_rows, self.pairs[:, 0], self.pairs[:, 1], 1.0 / self.lengths)


@dataclass(frozen=True)
class RelativePositionConstraint(HolonomicConstraint):
    """x_j − x_i = offset (two rows)."""

    i: int
    j: int
    offset: np.ndarray

    def __post_init__(self) -> None:
        i = _robot("RelativePositionConstraint.i", self.i)
        j = _robot("RelativePositionConstraint.j", self.j)
        if i == j:
            raise ShapeError(f"RelativePositionConstraint: i and j must differ, got {i}")
        object.__setattr__(
            self, "offset", _keep(as_float_array("RelativePositionConstraint.offset", self.offset, (2,)))
        )
        object.__setattr__(self, "robots", (i, j))
        object.__setattr__(self, "num_rows", 2)

    def residual(self, pos: np.ndarray) -> np.ndarray:
        return pos[:, self.j] - pos[:, self.i] - self.offset

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        out = np.zeros((b, 2, n_rob, 2))
        out[:, :, self.j, :] = np.eye(2)
        out[:, :, self.i, :] = -np.eye(2)
        return out.reshape(b, 2, 2 * n_rob)


@dataclass(frozen=True)
class PinConstraint(HolonomicConstraint):
    """x_i = point (two rows)."""

    robot: int
    point: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot", _robot("PinConstraint.robot", self.robot))
        object.__setattr__(self, "point", _keep(as_float_array("PinConstraint.point", self.point, (2,))))
        object.__setattr__(self, "robots", (self.robot,))
        object.__setattr__(self, "num_rows", 2)

    def residual(self, pos: np.ndarray) -> np.ndarray:
        return pos[:, self.robot] - self.point

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        out = np.zeros((b, 2, n_rob, 2))
        out[:, :, self.robot, :] = np.eye(2)
        return out.reshape(b, 2, 2 * n_rob)


@dataclass(frozen=True)
class LineConstraint(HolonomicConstraint):
    """Robot on the line through ``point`` along ``direction``: n·(x_i − p) = 0."""

    robot: int
    point: np.ndarray
    direction: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot", _robot("LineConstraint.robot", self.robot))
        object.__setattr__(self, "point", _keep(as_float_array("LineConstraint.point", self.point, (2,))))
        d = as_float_array("LineConstraint.direction", self.direction, (2,))
        norm = np.linalg.norm(d)
        if norm == 0:
            raise ShapeError("LineConstraint.direction: must be non-zero")
        object.__setattr__(self, "direction", _keep(d / norm))
        object.__setattr__(self, "robots", (self.robot,))
        object.__setattr__(self, "num_rows", 1)

    @property
    def normal(self) -> np.ndarray:
        return np.array([-self.direction[1], self.direction[0]])

    def residual(self, pos: np.ndarray) -> np.ndarray:
        return ((pos[:, self.robot] - self.point) @ self.normal)[:, None]

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        coef = np.broadcast_to(self.normal, (b, 2))
        return _sparse_rows(b, n_rob, [(0, self.robot, coef)], 1)


@dataclass(frozen=True)
class CollinearConstraint(HolonomicConstraint):
    """Robot ``m`` on the line through robots ``a`` and ``b``: c = ((x_m − x_a) × (x_b − x_a)) / |x_b − x_a|.

    With the bar lengths it makes a straight rigid line exact: a rigid set of distances alone is
    infinitesimally flexible when its points are collinear (the middle robot can move sideways).
    """

    a: int
    m: int
    b: int

    def __post_init__(self) -> None:
        idx = [_robot(f"CollinearConstraint.{k}", getattr(self, k)) for k in ("a", "m", "b")]
        if len(set(idx)) != 3:
            raise ShapeError(f"CollinearConstraint: robots a, m, b must differ, got {idx}")
        object.__setattr__(self, "robots", tuple(idx))
        object.__setattr__(self, "num_rows", 1)

    def residual(self, pos: np.ndarray) -> np.ndarray:
        u = pos[:, self.m] - pos[:, self.a]
        w = pos[:, self.b] - pos[:, self.a]
        return ((u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]) / np.linalg.norm(w, axis=-1))[:, None]

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        u = pos[:, self.m] - pos[:, self.a]
        w = pos[:, self.b] - pos[:, self.a]
        nw = np.linalg.norm(w, axis=-1, keepdims=True)
        f = (u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])[:, None]
        du = np.stack([w[:, 1], -w[:, 0]], -1) / nw
        dw = np.stack([-u[:, 1], u[:, 0]], -1) / nw - f * w / nw**3
        b, n_rob = pos.shape[:2]
        return _sparse_rows(b, n_rob, [(0, self.m, du), (0, self.b, dw), (0, self.a, -du - dw)], 1)

    def hessian(self, pos: np.ndarray) -> np.ndarray:
        # c = f/|w| with f = u × w = u·perp(w), u = x_m − x_a, w = x_b − x_a; second derivatives
        # in (u, w), then the chain rule to (x_a, x_m, x_b): u' = x_m' − x_a', w' = x_b' − x_a'.
        u = pos[:, self.m] - pos[:, self.a]
        w = pos[:, self.b] - pos[:, self.a]
        nw = np.linalg.norm(w, axis=-1)[:, None, None]
        f = (u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])[:, None, None]
        perp_w = np.stack([w[:, 1], -w[:, 0]], -1)
        df_dw = np.stack([-u[:, 1], u[:, 0]], -1)
        rot = np.array([[0.0, 1.0], [-1.0, 0.0]])  # ∂perp(w)/∂w
        h_uw = rot / nw - perp_w[:, :, None] * w[:, None, :] / nw**3  # ∂²c/∂u∂w
        ww = w[:, :, None] * w[:, None, :]
        h_ww = (
            -(df_dw[:, :, None] * w[:, None, :] + w[:, :, None] * df_dw[:, None, :]) / nw**3
            - f * np.eye(2) / nw**3
            + 3.0 * f * ww / nw**5
        )
        b, n_rob = pos.shape[:2]
        out = np.zeros((b, 1, n_rob, 2, n_rob, 2))
        # blocks in (u, w): [[0, h_uw], [h_uwᵀ, h_ww]]; x_a enters u and w with −1, x_m u, x_b w
        coef = {self.a: (-1.0, -1.0), self.m: (1.0, 0.0), self.b: (0.0, 1.0)}
        h_wu = h_uw.transpose(0, 2, 1)
        for p, (pu, pw) in coef.items():
            for q, (qu, qw) in coef.items():
                blk = pu * qw * h_uw + pw * qu * h_wu + pw * qw * h_ww
                out[:, 0, p, :, q, :] += blk
        return out.reshape(b, 1, 2 * n_rob, 2 * n_rob)


class _CircleRun:
    """Consecutive :class:`CircleConstraint` rows evaluated at once (same operations per row)."""

    def __init__(self, cons: Sequence[CircleConstraint]) -> None:
        self.num_rows = len(cons)
        self.robot = np.array([c.robot for c in cons], dtype=np.intp)
        self.rows = np.arange(len(cons))
        self.center = np.array([c.center for c in cons])
        self.r2 = np.array([c.radius**2 for c in cons], dtype=np.float64)
        self.two_r = np.array([2 * c.radius for c in cons], dtype=np.float64)
        self.radius = np.array([c.radius for c in cons], dtype=np.float64)[:, None]

    def residual(self, pos: np.ndarray) -> np.ndarray:
        e = pos[:, self.robot] - self.center
        return (np.sum(e * e, -1) - self.r2) / self.two_r

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        e = pos[:, self.robot] - self.center
        out = np.zeros((b, self.num_rows, n_rob, 2))
        out[:, self.rows, self.robot] += e / self.radius
        return out.reshape(b, self.num_rows, 2 * n_rob)

    def hessian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        out = np.zeros((b, self.num_rows, n_rob, 2, n_rob, 2))
        for k in range(self.num_rows):
            r = int(self.robot[k])
            out[:, k, r, :, r, :] = np.eye(2) / float(self.radius[k, 0])
        return out.reshape(b, self.num_rows, 2 * n_rob, 2 * n_rob)

    def weighted_hessian(self, pos: np.ndarray, weights: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        out = np.zeros((b, n_rob, 2, n_rob, 2))
        coef = weights / self.radius[:, 0]  # (B, k): w_k / R_k on robot k's own block
        for k in range(self.num_rows):
            r = self.robot[k]
            out[:, r, 0, r, 0] += coef[:, k]
            out[:, r, 1, r, 1] += coef[:, k]
        return out.reshape(b, 2 * n_rob, 2 * n_rob)


class _DistanceRun:
    """Consecutive :class:`DistanceConstraint` rows evaluated at once (same operations per row)."""

    def __init__(self, cons: Sequence[DistanceConstraint]) -> None:
        self.num_rows = len(cons)
        self.i = np.array([c.i for c in cons], dtype=np.intp)
        self.j = np.array([c.j for c in cons], dtype=np.intp)
        self.rows = np.arange(len(cons))
        self.l2 = np.array([c.length**2 for c in cons], dtype=np.float64)
        self.two_l = np.array([2 * c.length for c in cons], dtype=np.float64)
        self.length = np.array([c.length for c in cons], dtype=np.float64)[:, None]

    def residual(self, pos: np.ndarray) -> np.ndarray:
        e = pos[:, self.j] - pos[:, self.i]
        return (np.sum(e * e, -1) - self.l2) / self.two_l

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        e = (pos[:, self.j] - pos[:, self.i]) / self.length
        out = np.zeros((b, self.num_rows, n_rob, 2))
        out[:, self.rows, self.j] += e
        out[:, self.rows, self.i] += -e
        return out.reshape(b, self.num_rows, 2 * n_rob)

    def hessian(self, pos: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        return _pair_blocks(b, n_rob, self.num_rows, self.i, self.j, 1.0 / self.length[:, 0])

    def weighted_hessian(self, pos: np.ndarray, weights: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        out = np.zeros((b, n_rob, 2, n_rob, 2))
        coef = weights / self.length[:, 0]
        for k in range(self.num_rows):
            i, j = self.i[k], self.j[k]
            for p, q, sgn in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
                out[:, p, 0, q, 0] += sgn * coef[:, k]
                out[:, p, 1, q, 1] += sgn * coef[:, k]
        return out.reshape(b, 2 * n_rob, 2 * n_rob)


_RUNS = {CircleConstraint: _CircleRun, DistanceConstraint: _DistanceRun}


class _HolonomicStack:
    """The stacked c and Δ of a fixed tuple of constraints, runs of one simple kind batched."""

    def __init__(self, constraints: tuple[HolonomicConstraint, ...]) -> None:
        self.constraints = constraints
        parts: list = []
        k = 0
        while k < len(constraints):
            kind = type(constraints[k])
            run = _RUNS.get(kind)
            if run is None:
                parts.append(constraints[k])
                k += 1
                continue
            j = k
            while j < len(constraints) and type(constraints[j]) is kind:
                j += 1
            parts.append(run(constraints[k:j]))
            k = j
        self.parts = tuple(parts)

    def residual(self, pos: np.ndarray) -> np.ndarray:
        if len(self.parts) == 1:
            return self.parts[0].residual(pos)
        return np.concatenate([p.residual(pos) for p in self.parts], axis=1)

    def jacobian(self, pos: np.ndarray) -> np.ndarray:
        if len(self.parts) == 1:
            return self.parts[0].jacobian(pos)
        return np.concatenate([p.jacobian(pos) for p in self.parts], axis=1)

    def hessian(self, pos: np.ndarray) -> np.ndarray:
        """Stacked ∇²c (B, k, 2N, 2N)."""
        if len(self.parts) == 1:
            return self.parts[0].hessian(pos)
        return np.concatenate([p.hessian(pos) for p in self.parts], axis=1)

    def weighted_hessian(self, pos: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Σ_k w_k ∇²c_k (B, 2N, 2N) for weights (B, k) in stacking order."""
        out = None
        k = 0
        for p in self.parts:
            term = p.weighted_hessian(pos, weights[:, k : k + p.num_rows])
            out = term if out is None else out + term
            k += p.num_rows
        return out


_STACKS: dict[tuple[int, ...], _HolonomicStack] = {}


def _holonomic_stack(constraints: Sequence[HolonomicConstraint]) -> _HolonomicStack:
    """The (cached) :class:`_HolonomicStack` of ``constraints`` (frozen, so built once per tuple)."""
    cons = tuple(constraints)
    key = tuple(map(id, cons))
    st = _STACKS.get(key)
    if st is None:  # the cached tuple keeps its constraints alive, so their ids stay theirs
        if len(_STACKS) > 256:
            _STACKS.clear()
        st = _STACKS[key] = _HolonomicStack(cons)
    return st


def holonomic_residuals(constraints: Sequence[HolonomicConstraint], pos: np.ndarray) -> np.ndarray:
    """Stacked residuals c (B, k) alone: the first output of :func:`stack_holonomic`."""
    if not constraints:
        return np.zeros((pos.shape[0], 0))
    return _holonomic_stack(constraints).residual(pos)


def stack_holonomic(
    constraints: Sequence[HolonomicConstraint], pos: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Stack every holonomic constraint: c (B, k) and Δ (B, k, 2N)."""
    b, n_rob = pos.shape[:2]
    if not constraints:
        return np.zeros((b, 0)), np.zeros((b, 0, 2 * n_rob))
    st = _holonomic_stack(constraints)
    return st.residual(pos), st.jacobian(pos)


# ----------------------------------------------------------------------------- velocity level


class VelocityConstraint:
    """Δ'(X, θ, Ẋ) = 0. ``linear`` ones expose :meth:`rows` A(X, θ) (B, k, 2N) with A Ẋ = 0."""

    robots: tuple[int, ...] = ()
    num_rows: int = 0
    linear: bool = True
    #: True for the vehicle no-slip rows (they do not define the formation's motion)
    vehicle: bool = False

    def rows(self, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def residual(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Residual (B, k); for linear constraints A Ẋ."""
        b = pos.shape[0]
        return np.einsum("bkn,bn->bk", self.rows(pos, heading), vel.reshape(b, -1))

    def velocity_jacobian(
        self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray
    ) -> np.ndarray:
        """∂residual/∂Ẋ (B, k, 2N)."""
        return self.rows(pos, heading)

    def velocity_hessian(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """∂²residual/∂Ẋ² (B, k, 2N, 2N); zero for linear rows."""
        b, n_rob = vel.shape[:2]
        return np.zeros((b, self.num_rows, 2 * n_rob, 2 * n_rob))

    def velocity_residual(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """The residual in velocity units (B, k) [length/s], what is reported and tolerated.
        Linear rows here have unit coefficients, so it is :meth:`residual`."""
        return self.residual(pos, heading, vel)

    def quadratic_form(self, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """Q (B, k, 2N, 2N) with residual_k = Ẋᵀ Q_k Ẋ: what a nonlinear row must provide (every
        nonlinear row here is a homogeneous quadratic form in Ẋ, DESIGN §5)."""
        raise NotImplementedError(
            f"{self.describe()}: a nonlinear velocity constraint must be a quadratic form in the "
            "velocity (provide quadratic_form)"
        )

    def check(self, num_robots: int) -> None:
        for r in self.robots:
            if r >= num_robots:
                raise ShapeError(
                    f"{self.describe()}: robot index {r} out of range for {num_robots} robots"
                )

    def describe(self) -> str:
        return f"{type(self).__name__}(robots={list(self.robots)})"


@dataclass(frozen=True)
class NoSlipConstraint(VelocityConstraint):
    """Non-holonomic vehicle: −sin θ_i ẋ_i + cos θ_i ẏ_i = 0 (no sideways slip)."""

    robot: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot", _robot("NoSlipConstraint.robot", self.robot))
        object.__setattr__(self, "robots", (self.robot,))
        object.__setattr__(self, "num_rows", 1)
        object.__setattr__(self, "vehicle", True)

    def rows(self, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
        th = heading[:, self.robot]
        coef = np.stack([-np.sin(th), np.cos(th)], -1)
        return _sparse_rows(pos.shape[0], pos.shape[1], [(0, self.robot, coef)], 1)


@dataclass(frozen=True)
class PursuitConstraint(VelocityConstraint):
    """Robot ``follower`` moves along the line to ``target``: û^⊥ · ẋ_f = 0, û = (x_t − x_f)/|·|."""

    follower: int
    target: int

    def __post_init__(self) -> None:
        f = _robot(f"{type(self).__name__}.follower", self.follower)
        t = _robot(f"{type(self).__name__}.target", self.target)
        if f == t:
            raise ShapeError(f"{type(self).__name__}: follower and target must differ, got {f}")
        object.__setattr__(self, "robots", (f, t))
        object.__setattr__(self, "num_rows", 1)

    def rows(self, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
        e = pos[:, self.target] - pos[:, self.follower]
        norm = np.linalg.norm(e, axis=-1, keepdims=True)
        u = e / np.where(norm > 0, norm, 1.0)
        perp = np.stack([-u[:, 1], u[:, 0]], -1)
        return _sparse_rows(pos.shape[0], pos.shape[1], [(0, self.follower, perp)], 1)


@dataclass(frozen=True)
class TowingConstraint(PursuitConstraint):
    """Trailer ``follower`` towed by ``target`` (its leader): its velocity lies along the bar.

    Pair it with a :class:`DistanceConstraint` for the bar length (the scenario loader does):
    this is the paper's "non-holonomic formation constraint between holonomic robots".
    """

    @property
    def leader(self) -> int:
        return self.target


@dataclass(frozen=True)
class EqualSpeedConstraint(VelocityConstraint):
    """|ẋ_i|² − |ẋ_j|² = 0 (nonlinear)."""

    i: int
    j: int

    def __post_init__(self) -> None:
        i, j = _robot("EqualSpeedConstraint.i", self.i), _robot("EqualSpeedConstraint.j", self.j)
        if i == j:
            raise ShapeError(f"EqualSpeedConstraint: i and j must differ, got {i}")
        object.__setattr__(self, "robots", (i, j))
        object.__setattr__(self, "num_rows", 1)
        object.__setattr__(self, "linear", False)

    def residual(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        vi, vj = vel[:, self.i], vel[:, self.j]
        return (np.sum(vi * vi, -1) - np.sum(vj * vj, -1))[:, None]

    def velocity_jacobian(
        self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray
    ) -> np.ndarray:
        return _sparse_rows(
            pos.shape[0],
            pos.shape[1],
            [(0, self.i, 2 * vel[:, self.i]), (0, self.j, -2 * vel[:, self.j])],
            1,
        )

    def velocity_hessian(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        b, n_rob = vel.shape[:2]
        out = np.zeros((b, 1, n_rob, 2, n_rob, 2))
        out[:, 0, self.i, :, self.i, :] = 2 * np.eye(2)
        out[:, 0, self.j, :, self.j, :] = -2 * np.eye(2)
        return out.reshape(b, 1, 2 * n_rob, 2 * n_rob)

    def quadratic_form(self, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        return 0.5 * self.velocity_hessian(pos, heading, np.zeros((b, n_rob, 2)))

    def velocity_residual(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """|ẋ_i| − |ẋ_j| [length/s]."""
        return (np.linalg.norm(vel[:, self.i], axis=-1) - np.linalg.norm(vel[:, self.j], axis=-1))[:, None]


@dataclass(frozen=True)
class ParallelHeadingConstraint(VelocityConstraint):
    """ẋ_i × ẋ_j = 0: the two robots move along parallel lines (nonlinear)."""

    i: int
    j: int

    def __post_init__(self) -> None:
        i, j = (
            _robot("ParallelHeadingConstraint.i", self.i),
            _robot("ParallelHeadingConstraint.j", self.j),
        )
        if i == j:
            raise ShapeError(f"ParallelHeadingConstraint: i and j must differ, got {i}")
        object.__setattr__(self, "robots", (i, j))
        object.__setattr__(self, "num_rows", 1)
        object.__setattr__(self, "linear", False)

    def residual(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        vi, vj = vel[:, self.i], vel[:, self.j]
        return (vi[:, 0] * vj[:, 1] - vi[:, 1] * vj[:, 0])[:, None]

    def velocity_jacobian(
        self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray
    ) -> np.ndarray:
        vi, vj = vel[:, self.i], vel[:, self.j]
        di = np.stack([vj[:, 1], -vj[:, 0]], -1)
        dj = np.stack([-vi[:, 1], vi[:, 0]], -1)
        return _sparse_rows(pos.shape[0], pos.shape[1], [(0, self.i, di), (0, self.j, dj)], 1)

    def velocity_hessian(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        b, n_rob = vel.shape[:2]
        out = np.zeros((b, 1, n_rob, 2, n_rob, 2))
        cross = np.array([[0.0, 1.0], [-1.0, 0.0]])  # ∂²(a×b)/∂a∂b
        out[:, 0, self.i, :, self.j, :] = cross
        out[:, 0, self.j, :, self.i, :] = cross.T
        return out.reshape(b, 1, 2 * n_rob, 2 * n_rob)

    def quadratic_form(self, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
        b, n_rob = pos.shape[:2]
        return 0.5 * self.velocity_hessian(pos, heading, np.zeros((b, n_rob, 2)))

    def velocity_residual(self, pos: np.ndarray, heading: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """(ẋ_i × ẋ_j) / max(|ẋ_i|, |ẋ_j|) [length/s]: the slower robot's speed across the
        faster one's direction of motion (0 when both stand)."""
        vi, vj = vel[:, self.i], vel[:, self.j]
        top = np.maximum(np.linalg.norm(vi, axis=-1), np.linalg.norm(vj, axis=-1))
        cross = vi[:, 0] * vj[:, 1] - vi[:, 1] * vj[:, 0]
        return np.where(top > 0, cross / np.where(top > 0, top, 1.0), 0.0)[:, None]
