"""Scalar field terms φ = φ_ext + φ_int (paper eq. 14; DESIGN §3).

Every term maps a batch of team configurations ``pos`` (B, N, 2) to

* ``value`` (B,)        φ(X, t)
* ``grad``  (B, n)      ∂φ/∂X, with X = [x1, y1, …, xN, yN] and n = 2N
* ``hess``  (B, n, n)   J(φ) = ∂²φ/∂X² (paper eq. 12), exact and symmetric
* ``grad_t`` (B, n)     ∂g/∂t, for time-dependent fields (moving goals), else ``None``

Terms add (:func:`evaluate_fields`); the law only ever sees the sum. Terms are frozen
dataclasses holding their parameters; parameters may carry a leading batch axis
(broadcast against B) so that per-env goals, slot offsets or stiffness multipliers
(the ``shaping`` action mode) are plain data, rebuilt with :func:`dataclasses.replace`.
No pymunk here: the obstacle term reads distances, normals and curvature radii from
:class:`ObstacleGeometry`, which the world layer fills.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from formation_env import _jit
from formation_env._records import build
from formation_env.errors import NonFiniteError, ShapeError
from formation_env.law import _kernels
from formation_env.law import _local_kernels as _lk
from formation_env.law._checks import as_float_array, check_indices, check_positive
from formation_env.law.blocks import GroupLayout

__all__ = [
    "CentroidGoal",
    "CirclePath",
    "DisplacementFormation",
    "DistanceFormation",
    "FieldContext",
    "FieldEval",
    "FieldTerm",
    "GoalAttraction",
    "ObstacleGeometry",
    "ObstacleRepulsion",
    "PolylinePath",
    "RobotRepulsion",
    "StaticTarget",
    "Trajectory",
    "UniformField",
    "evaluate_field_blocks",
    "evaluate_fields",
    "firas",
    "trusted_inputs",
]


# ----------------------------------------------------------------------------- containers


@dataclass(frozen=True)
class FieldEval:
    """Value, gradient, Hessian (and time derivative of the gradient) of a field."""

    value: np.ndarray  # (B,)
    grad: np.ndarray  # (B, n)
    hess: np.ndarray  # (B, n, n)
    grad_t: np.ndarray | None = None  # (B, n)

    def __add__(self, other: FieldEval) -> FieldEval:
        if self.grad_t is None:
            gt = other.grad_t
        elif other.grad_t is None:
            gt = self.grad_t
        else:
            gt = self.grad_t + other.grad_t
        return FieldEval(
            self.value + other.value, self.grad + other.grad, self.hess + other.hess, gt
        )


@dataclass(frozen=True)
class ObstacleGeometry:
    """Per-robot obstacle distance data, K candidate shapes per robot (padded with ``mask``).

    * ``distance`` (B, N, K): distance from the robot *centre* to the shape surface
      (negative inside), as pymunk's ``point_query`` reports it.
    * ``normal`` (B, N, K, 2): unit gradient of that distance (points away from the shape).
    * ``rho`` (B, N, K): distance from the robot centre to the centre of curvature of the
      nearest boundary point; ``inf`` on a flat face. ∇²distance = (I − u uᵀ)/ρ.
    * ``mask`` (B, N, K): which entries are real (False entries are ignored).
    * ``velocity`` (B, N, K, 2) or ``None``: the velocity [length/s] of the entry's obstacle
      (a kinematic shape translating with the world's motion model) at the query time;
      ``None`` when every listed obstacle is static. The FIRAS term turns it into the
      time derivative of its gradient, ∂g/∂t = −(∇²φ_entry) · velocity (DESIGN §4 step 3).
    """

    distance: np.ndarray
    normal: np.ndarray
    rho: np.ndarray
    mask: np.ndarray
    velocity: np.ndarray | None = None

    @staticmethod
    def empty(batch: int, num_robots: int) -> ObstacleGeometry:
        return ObstacleGeometry(
            np.zeros((batch, num_robots, 0)),
            np.zeros((batch, num_robots, 0, 2)),
            np.zeros((batch, num_robots, 0)),
            np.zeros((batch, num_robots, 0), dtype=bool),
        )


@dataclass(frozen=True)
class FieldContext:
    """What a field may depend on besides X: time ``t`` (B,) and obstacle geometry."""

    t: np.ndarray
    obstacles: ObstacleGeometry | None = None


class _Accumulator:
    """Running sums of value, gradient, Hessian and ∂g/∂t that compiled terms add into."""

    def __init__(self, b: int, n: int) -> None:
        self.val = np.zeros(b)
        self.grad = np.zeros((b, n))
        self.hess = np.zeros((b, n, n))
        self._grad_t: np.ndarray | None = None

    @property
    def grad_t(self) -> np.ndarray:
        if self._grad_t is None:
            self._grad_t = np.zeros_like(self.grad)
        return self._grad_t

    def add(self, fe: FieldEval) -> None:
        self.val += fe.value
        self.grad += fe.grad
        self.hess += fe.hess
        if fe.grad_t is not None:
            self.grad_t[...] += fe.grad_t

    def result(self) -> FieldEval:
        return build(FieldEval, self.val, self.grad, self.hess, self._grad_t)

    def launch(self, dense, blocks, b: int, head: tuple, tail: tuple = (), block_extra: tuple = ()) -> None:
        """Run a term's compiled kernel into these sums: ``dense(*head, val, grad, hess, *tail)``
        (the (serial, parallel) pair picked for ``b`` rows); :class:`_BlockAccumulator` runs its
        block twin ``blocks`` with the layout's arguments (and ``block_extra``) before ``tail``.
        One ``accumulate`` per term then serves both schemes."""
        _jit.pick(dense, b)(*head, self.val, self.grad, self.hess, *tail)


class _BlockAccumulator(_Accumulator):
    """:class:`_Accumulator` whose ``hess`` holds the group blocks (B, H) of a
    :class:`~formation_env.law.blocks.GroupLayout` instead of the dense Hessian."""

    def __init__(self, b: int, n: int, layout: GroupLayout) -> None:
        self.val = np.zeros(b)
        self.grad = np.zeros((b, n))
        self.hess = np.zeros((b, layout.total))
        self._grad_t = None
        self.layout = layout

    def launch(self, dense, blocks, b: int, head: tuple, tail: tuple = (), block_extra: tuple = ()) -> None:
        _jit.pick(blocks, b)(
            *head, self.val, self.grad, self.hess, *self.layout.kernel_args(), *block_extra, *tail
        )


class FieldTerm:
    """Base class of field terms. Subclasses implement :meth:`evaluate`.

    Terms with a compiled kernel also override :meth:`accumulate`, which adds the same
    value, gradient and Hessian into running sums without building per-term arrays.

    The local scheme needs only the diagonal blocks J_GG of the Hessian, one per constrained
    group (:class:`~formation_env.law.blocks.GroupLayout`): :meth:`evaluate_blocks` returns them
    (numpy; by default cut out of :meth:`evaluate`'s dense Hessian, which is their definition)
    and :meth:`accumulate_blocks` adds them into running sums (compiled where a block kernel
    exists). The shipped terms compute the blocks directly, in O(N + E) per row.
    """

    def evaluate(self, pos: np.ndarray, ctx: FieldContext) -> FieldEval:
        raise NotImplementedError

    def accumulate(self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator) -> None:
        acc.add(self.evaluate(pos, ctx))

    def evaluate_blocks(self, pos: np.ndarray, ctx: FieldContext, layout: GroupLayout) -> FieldEval:
        """Value (B,), gradient (B, n), the group blocks (B, H) of the Hessian (in ``hess``) and
        ∂g/∂t (B, n) or ``None``."""
        fe = self.evaluate(pos, ctx)
        return FieldEval(fe.value, fe.grad, layout.from_dense(fe.hess), fe.grad_t)

    #: whether :meth:`accumulate` launches its kernel through ``acc.launch`` with a block twin
    #: (then it serves :meth:`accumulate_blocks` too)
    _compiled_blocks = False

    def accumulate_blocks(
        self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator, layout: GroupLayout
    ) -> None:
        if self._compiled_blocks:
            self.accumulate(pos, ctx, acc)
        else:
            acc.add(self.evaluate_blocks(pos, ctx, layout))


def evaluate_fields(terms: Sequence[FieldTerm], pos: np.ndarray, ctx: FieldContext) -> FieldEval:
    """Sum of the terms (paper eq. 14): φ = φ_ext + φ_int, its gradient and Hessian J(φ).

    With the compiled kernels on (:func:`formation_env._jit.enabled`) the terms add into
    shared sums; otherwise each term's numpy :meth:`FieldTerm.evaluate` is summed.
    """
    pos = _check_pos(pos, None, "evaluate_fields")
    b, n_rob = pos.shape[0], pos.shape[1]
    n = 2 * n_rob
    if _jit.enabled():
        acc = _Accumulator(b, n)
        for term in terms:
            term.accumulate(pos, ctx, acc)
        return acc.result()
    total = FieldEval(np.zeros(b), np.zeros((b, n)), np.zeros((b, n, n)), None)
    for term in terms:
        total = total + term.evaluate(pos, ctx)
    return total


def evaluate_field_blocks(
    terms: Sequence[FieldTerm], pos: np.ndarray, ctx: FieldContext, layout: GroupLayout
) -> FieldEval:
    """:func:`evaluate_fields` for the local scheme: the same value, gradient and ∂g/∂t, and in
    ``hess`` the diagonal blocks J_GG of the Hessian, flat (B, H) as ``layout`` lays them out
    (DESIGN §4, "Local scheme"). Compiled terms add into shared sums (with the kernels on);
    otherwise each term's numpy :meth:`FieldTerm.evaluate_blocks` is summed."""
    pos = _check_pos(pos, None, "evaluate_field_blocks")
    b, n_rob = pos.shape[0], pos.shape[1]
    if n_rob != layout.num_robots:
        raise ShapeError(
            f"evaluate_field_blocks: pos has {n_rob} robots, the group layout {layout.num_robots}"
        )
    n = 2 * n_rob
    if _jit.enabled():
        acc = _BlockAccumulator(b, n, layout)
        for term in terms:
            term.accumulate_blocks(pos, ctx, acc, layout)
        return acc.result()
    total = FieldEval(np.zeros(b), np.zeros((b, n)), np.zeros((b, layout.total)), None)
    for term in terms:
        total = total + term.evaluate_blocks(pos, ctx, layout)
    return total


# ----------------------------------------------------------------------------- helpers

_I2 = np.eye(2)


def _pair_grad_sparse(i: np.ndarray, j: np.ndarray, ge: np.ndarray, n_rob: int) -> np.ndarray:
    """:func:`_pair_grad` by scatter-adds, O(E) (no N × E incidence matrix)."""
    b = ge.shape[0]
    out = np.zeros((b, n_rob, 2))
    np.add.at(out, (slice(None), j), ge)
    np.add.at(out, (slice(None), i), -ge)
    return out.reshape(b, 2 * n_rob)


def _block_diag(blocks: np.ndarray) -> np.ndarray:
    """(B, N, 2, 2) per-robot blocks -> (B, 2N, 2N) block-diagonal matrix."""
    b, n_rob = blocks.shape[:2]
    out = np.zeros((b, n_rob, 2, n_rob, 2))
    ar = np.arange(n_rob)
    out[:, ar, :, ar, :] = blocks.transpose(1, 0, 2, 3)
    return out.reshape(b, 2 * n_rob, 2 * n_rob)


@functools.lru_cache(maxsize=256)
def _incidence(i_bytes: bytes, j_bytes: bytes, n_rob: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """Signed (j: +1, i: −1) and unsigned incidence matrices (N, E) of an edge list, and whether
    its unordered pairs are unique (then each off-diagonal block belongs to one edge)."""
    i = np.frombuffer(i_bytes, dtype=np.intp)
    j = np.frombuffer(j_bytes, dtype=np.intp)
    e = np.arange(i.size)
    signed = np.zeros((n_rob, i.size))
    np.add.at(signed, (j, e), 1.0)
    np.add.at(signed, (i, e), -1.0)
    unsigned = np.zeros((n_rob, i.size))
    np.add.at(unsigned, (i, e), 1.0)
    np.add.at(unsigned, (j, e), 1.0)
    pairs = np.sort(np.stack([i, j], 1), axis=1)
    unique = len(np.unique(pairs, axis=0)) == len(pairs) if len(pairs) else True
    return signed, unsigned, unique


def _pair_hessian(i: np.ndarray, j: np.ndarray, k: np.ndarray, n_rob: int) -> np.ndarray:
    """Hessian of Σ_e ψ_e(x_j − x_i) given the per-edge 2×2 Hessians ``k`` (B, E, 2, 2)."""
    b = k.shape[0]
    _, unsigned, unique = _incidence(i.tobytes(), j.tobytes(), n_rob)
    h = np.zeros((b, n_rob, n_rob, 2, 2))
    ar = np.arange(n_rob)
    h[:, ar, ar] = np.einsum("ne,bexy->bnxy", unsigned, k)
    if unique:
        h[:, i, j] = -k
        h[:, j, i] = -k
    else:
        np.add.at(h, (slice(None), i, j), -k)
        np.add.at(h, (slice(None), j, i), -k)
    return h.transpose(0, 1, 3, 2, 4).reshape(b, 2 * n_rob, 2 * n_rob)


def _pair_grad(i: np.ndarray, j: np.ndarray, ge: np.ndarray, n_rob: int) -> np.ndarray:
    """Gradient of Σ_e ψ_e(x_j − x_i) given ∂ψ_e/∂e (B, E, 2): +ge on j, −ge on i."""
    b = ge.shape[0]
    signed, _, _ = _incidence(i.tobytes(), j.tobytes(), n_rob)
    return np.einsum("ne,bed->bnd", signed, ge).reshape(b, 2 * n_rob)


def _edges(name: str, edges: object, n_rob: int | None = None) -> np.ndarray:
    e = np.asarray(edges)
    if e.size == 0:
        return np.zeros((0, 2), dtype=np.intp)
    if e.ndim != 2 or e.shape[1] != 2 or not np.issubdtype(e.dtype, np.integer):
        raise ShapeError(
            f"{name}: expected an integer array of robot pairs, shape (E, 2), got {e.shape}"
        )
    if np.any(e[:, 0] == e[:, 1]):
        raise ShapeError(
            f"{name}: an edge joins a robot to itself: {e[e[:, 0] == e[:, 1]][0].tolist()}"
        )
    if n_rob is not None:
        check_indices(name, e, n_rob)
    return e.astype(np.intp)


def _per_edge(
    name: str, value: object, num_edges: int, trailing: tuple[int, ...] = ()
) -> np.ndarray:
    """Edge parameter of shape (E, *trailing) or (B, E, *trailing); scalars broadcast."""
    arr = as_float_array(name, value)
    if arr.ndim == 0:
        return np.broadcast_to(arr, (num_edges, *trailing))
    if arr.shape == (num_edges, *trailing) or (
        arr.ndim == 2 + len(trailing) and arr.shape[1:] == (num_edges, *trailing)
    ):
        return arr
    raise ShapeError(
        f"{name}: expected shape {(num_edges, *trailing)} or (B, {num_edges}"
        f"{''.join(', ' + str(t) for t in trailing)}), got {arr.shape}"
    )


_TRUSTED = contextvars.ContextVar("formation_env_trusted_inputs", default=False)


@contextlib.contextmanager
def trusted_inputs() -> Iterator[None]:
    """Skip the per-term input checks inside this block.

    For callers that validated ``pos``, ``t`` and the obstacle geometry once already
    (``law_step`` does); the checks cost more than the field itself at small batch sizes.
    """
    token = _TRUSTED.set(True)
    try:
        yield
    finally:
        _TRUSTED.reset(token)


def _check_pos(pos: np.ndarray, n_rob: int | None, term: str) -> np.ndarray:
    """``pos`` as a float64 (B, N, 2) array of finite values, or a ShapeError/NonFiniteError."""
    if _TRUSTED.get():  # finite (B, N, 2) float64 already; only the robot count can differ
        if n_rob is None or pos.shape[1] == n_rob:
            return pos
    pos = as_float_array(f"{term}: pos", pos, finite=False)
    if pos.ndim != 3 or pos.shape[2] != 2 or (n_rob is not None and pos.shape[1] != n_rob):
        want = f"(B, {n_rob if n_rob is not None else 'N'}, 2)"
        raise ShapeError(f"{term}: pos must have shape {want}, got {pos.shape}")
    return as_float_array(f"{term}: pos", pos)


def _check_t(ctx: FieldContext, b: int, term: str) -> np.ndarray:
    """``ctx.t`` as a finite (B,) array (time-dependent terms only)."""
    if _TRUSTED.get():
        return ctx.t
    return as_float_array(f"{term}: ctx.t", ctx.t, (b,))


def _bcast(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """np.broadcast_to with an error naming the (batched) parameter that does not fit."""
    try:
        return np.broadcast_to(value, shape)
    except ValueError:
        raise ShapeError(
            f"{name}: shape {np.shape(value)} does not broadcast to {shape} "
            f"(a per-env parameter must have the batch size of pos)"
        ) from None


def _cached(term: FieldTerm, key: object, make, *args):
    """``make(*args)`` computed once per frozen ``term`` and ``key`` (read-only results)."""
    cache = term.__dict__.setdefault("_jit_cache", {})
    if key not in cache:
        value = make(*args)
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, np.ndarray) and v.flags.writeable:
                v.setflags(write=False)
        cache[key] = value
    return cache[key]


def _keep(a: np.ndarray) -> np.ndarray:
    """A read-only copy of a term's parameter: frozen terms own their data, so a caller editing
    its array in place changes neither the numpy path's answer nor the kernels' cached copies."""
    out = np.array(a, copy=True)
    out.setflags(write=False)
    return out


def _rot(alpha: np.ndarray) -> np.ndarray:
    c, s = np.cos(alpha), np.sin(alpha)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def firas(
    d: np.ndarray, eta: float | np.ndarray, d0: float | np.ndarray, d_min: float | np.ndarray
):
    """FIRAS potential ½η(1/d − 1/d0)² on 0 < d < d0 (0 beyond d0) and its first two derivatives.

    Below ``d_min`` (> 0) the potential continues as its second-order Taylor polynomial at
    ``d_min``, so φ, φ', φ'' stay finite (and exact for that extension) even at contact.
    Returns (φ, φ', φ'') with the shape of ``d``.
    """
    d = np.asarray(d, dtype=np.float64)
    de = np.maximum(d, d_min)
    inside = d < d0
    q = 1.0 / de - 1.0 / d0
    p0 = 0.5 * eta * q * q
    p1 = -eta * q / de**2
    p2 = eta * (1.0 / de**4 + 2.0 * q / de**3)
    below = d < d_min
    dd = np.where(below, d - d_min, 0.0)
    phi = p0 + p1 * dd + 0.5 * p2 * dd * dd
    dphi = p1 + p2 * dd
    zero = np.zeros_like(d)
    return (np.where(inside, phi, zero), np.where(inside, dphi, zero), np.where(inside, p2, zero))


# ----------------------------------------------------------------------------- trajectories


class Trajectory:
    """A goal point moving in time: ``position(t)`` and ``velocity(t)``, (B,) -> (B, 2)."""

    def position(self, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def velocity(self, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @property
    def moving(self) -> bool:
        return True


@dataclass(frozen=True)
class StaticTarget(Trajectory):
    """A fixed point, shape (2,) or per env (B, 2)."""

    point: np.ndarray

    def __post_init__(self) -> None:
        arr = as_float_array("StaticTarget.point", self.point)
        if arr.shape[-1:] != (2,) or arr.ndim > 2:
            raise ShapeError(f"StaticTarget.point: expected shape (2,) or (B, 2), got {arr.shape}")
        object.__setattr__(self, "point", _keep(arr))

    def position(self, t: np.ndarray) -> np.ndarray:
        return _bcast("StaticTarget.point", self.point, (np.shape(t)[0], 2))

    def velocity(self, t: np.ndarray) -> np.ndarray:
        return np.zeros((t.shape[0], 2))

    @property
    def moving(self) -> bool:
        return False


@dataclass(frozen=True)
class PolylinePath(Trajectory):
    """Constant-speed motion along waypoints (W, 2); stops at the end or loops (``loop``)."""

    waypoints: np.ndarray
    speed: float
    loop: bool = False
    start_time: float = 0.0

    def __post_init__(self) -> None:
        w = as_float_array("PolylinePath.waypoints", self.waypoints, (None, 2))
        if w.shape[0] < 2:
            raise ShapeError(f"PolylinePath.waypoints: need at least 2 waypoints, got {w.shape[0]}")
        if not (np.isfinite(self.speed) and self.speed > 0):
            raise ShapeError(f"PolylinePath.speed: must be positive and finite, got {self.speed}")
        pts = np.vstack([w, w[:1]]) if self.loop else w
        seg = np.diff(pts, axis=0)
        length = np.linalg.norm(seg, axis=1)
        if np.any(length <= 0):
            raise ShapeError("PolylinePath.waypoints: consecutive waypoints must differ")
        object.__setattr__(self, "waypoints", _keep(w))
        object.__setattr__(self, "_pts", pts)
        object.__setattr__(self, "_seg", seg)
        object.__setattr__(self, "_len", length)
        object.__setattr__(self, "_cum", np.concatenate([[0.0], np.cumsum(length)]))

    def _locate(self, t: np.ndarray):
        t = np.asarray(t, dtype=np.float64)
        s = self.speed * np.maximum(t - self.start_time, 0.0)
        total = self._cum[-1]
        # the target waits at the first waypoint until start_time: zero velocity there too
        moving = t >= self.start_time
        if self.loop:
            s = np.mod(s, total)
        else:
            moving &= s < total
            s = np.minimum(s, total)
        k = np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._len) - 1)
        frac = (s - self._cum[k]) / self._len[k]
        return k, frac, moving

    def position(self, t: np.ndarray) -> np.ndarray:
        k, frac, _ = self._locate(t)
        return self._pts[k] + frac[:, None] * self._seg[k]

    def velocity(self, t: np.ndarray) -> np.ndarray:
        k, _, moving = self._locate(t)
        v = self.speed * self._seg[k] / self._len[k][:, None]
        return np.where(moving[:, None], v, 0.0)


@dataclass(frozen=True)
class CirclePath(Trajectory):
    """p(t) = c + r (cos(ω t + φ0), sin(ω t + φ0))."""

    center: np.ndarray
    radius: float
    angular_speed: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _keep(as_float_array("CirclePath.center", self.center, (2,))))
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ShapeError(f"CirclePath.radius: must be positive and finite, got {self.radius}")
        for name in ("angular_speed", "phase"):
            if not np.isfinite(getattr(self, name)):
                raise NonFiniteError(
                    f"CirclePath.{name}: must be finite, got {getattr(self, name)}"
                )

    def position(self, t: np.ndarray) -> np.ndarray:
        a = self.angular_speed * t + self.phase
        return self.center + self.radius * np.stack([np.cos(a), np.sin(a)], -1)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        a = self.angular_speed * t + self.phase
        return self.radius * self.angular_speed * np.stack([-np.sin(a), np.cos(a)], -1)


def _huber(e: np.ndarray, radius: float | None):
    """ρ(|e|) = ½|e|² (quadratic) or Huber beyond ``radius``: value, ∂/∂e, ∂²/∂e², e (..., 2)."""
    sq = np.sum(e * e, axis=-1)
    if radius is None:
        hess = np.broadcast_to(_I2, (*e.shape[:-1], 2, 2)).copy()
        return 0.5 * sq, e.copy(), hess
    r = float(radius)
    norm = np.sqrt(sq)
    outer = norm > r
    safe = np.where(outer, norm, 1.0)
    u = e / safe[..., None]
    val = np.where(outer, r * (norm - 0.5 * r), 0.5 * sq)
    grad = np.where(outer[..., None], r * u, e)
    h_out = (r / safe)[..., None, None] * (_I2 - u[..., :, None] * u[..., None, :])
    hess = np.where(outer[..., None, None], h_out, _I2)
    return val, grad, hess


# ----------------------------------------------------------------------------- external fields


@dataclass(frozen=True)
class GoalAttraction(FieldTerm):
    """Per-robot slot attraction φ = Σ_i w_i k ρ(x_i − (p(t) + o_i)), ρ quadratic or Huber.

    ``target`` is a :class:`Trajectory` (a point, or a path: φ(X, t) as in the paper's
    Definition 1); ``offsets`` (N, 2) or (B, N, 2) are the slots relative to it;
    ``weights`` (N,) selects or weights robots (default all 1).
    """

    stiffness: float
    target: Trajectory
    offsets: np.ndarray
    weights: np.ndarray | None = None
    huber_radius: float | None = None

    _compiled_blocks = True  # accumulate serves the local scheme's blocks too

    def __post_init__(self) -> None:
        if not np.isfinite(self.stiffness) or self.stiffness <= 0:
            raise ShapeError(f"GoalAttraction.stiffness: must be positive, got {self.stiffness}")
        off = as_float_array("GoalAttraction.offsets", self.offsets)
        if off.shape[-1:] != (2,) or off.ndim not in (2, 3):
            raise ShapeError(
                f"GoalAttraction.offsets: expected (N, 2) or (B, N, 2), got {off.shape}"
            )
        object.__setattr__(self, "offsets", _keep(off))
        if self.weights is not None:
            w = as_float_array("GoalAttraction.weights", self.weights, (off.shape[-2],))
            check_positive("GoalAttraction.weights", w, strict=False)
            object.__setattr__(self, "weights", _keep(w))
        if self.huber_radius is not None and not self.huber_radius > 0:
            raise ShapeError(
                f"GoalAttraction.huber_radius: must be positive, got {self.huber_radius}"
            )

    def slot_targets(self, t: np.ndarray) -> np.ndarray:
        """(B, N, 2) world positions of the slots at time t."""
        t = np.asarray(t, dtype=np.float64)
        off = _bcast("GoalAttraction.offsets", self.offsets, (t.shape[0], *self.offsets.shape[-2:]))
        return self.target.position(t)[:, None, :] + off

    def evaluate(self, pos: np.ndarray, ctx: FieldContext) -> FieldEval:
        n_rob = self.offsets.shape[-2]
        pos = _check_pos(pos, n_rob, "GoalAttraction")
        b = pos.shape[0]
        t = _check_t(ctx, b, "GoalAttraction")
        e = pos - self.slot_targets(t)
        val, grad, hess = _huber(e, self.huber_radius)
        w = self.stiffness * (np.ones(n_rob) if self.weights is None else self.weights)
        val = np.sum(w * val, axis=-1)
        grad = w[:, None] * grad
        hess = w[:, None, None] * hess
        grad_t = None
        if self.target.moving:
            vel = self.target.velocity(t)  # (B, 2)
            grad_t = -np.einsum("bnij,bj->bni", hess, vel).reshape(b, -1)
        return FieldEval(val, grad.reshape(b, -1), _block_diag(hess), grad_t)

    def kernel_args(self, b: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(slots, weights, Huber radius) as ``goal_kernel`` takes them, for ``b`` rows at ``t``."""
        n_rob = self.offsets.shape[-2]
        # the term is frozen: a static target's slots (per batch size) are computed once
        moving = self.target.moving
        slots = self.slot_targets(t) if moving else _cached(self, ("slots", b), self.slot_targets, t)
        w = _cached(
            self,
            "w",
            lambda: self.stiffness * (np.ones(n_rob) if self.weights is None else self.weights),
        )
        return slots, w, -1.0 if self.huber_radius is None else float(self.huber_radius)

    def accumulate(self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator) -> None:
        n_rob = self.offsets.shape[-2]
        pos = _check_pos(pos, n_rob, "GoalAttraction")
        b = pos.shape[0]
        t = _check_t(ctx, b, "GoalAttraction")
        moving = self.target.moving
        slots, w, r = self.kernel_args(b, t)
        vel = self.target.velocity(t) if moving else slots[:, 0]
        gt = acc.grad_t if moving else acc.grad
        acc.launch(_kernels.goal_kernel, _lk.goal_blocks_kernel, b, (pos, slots, w, r, vel, moving), (gt,))

    def evaluate_blocks(self, pos: np.ndarray, ctx: FieldContext, layout: GroupLayout) -> FieldEval:
        n_rob = self.offsets.shape[-2]
        pos = _check_pos(pos, n_rob, "GoalAttraction")
        b = pos.shape[0]
        t = _check_t(ctx, b, "GoalAttraction")
        val, grad, hess = _huber(pos - self.slot_targets(t), self.huber_radius)
        w = self.stiffness * (np.ones(n_rob) if self.weights is None else self.weights)
        hess = w[:, None, None] * hess
        grad_t = None
        if self.target.moving:
            grad_t = -np.einsum("bnij,bj->bni", hess, self.target.velocity(t)).reshape(b, -1)
        blocks = np.zeros((b, layout.total))
        layout.add_robot_blocks(blocks, hess)
        return FieldEval(np.sum(w * val, axis=-1), (w[:, None] * grad).reshape(b, -1), blocks, grad_t)



@dataclass(frozen=True)
class CentroidGoal(FieldTerm):
    """Attraction of the M-weighted team centroid c(X) = Σ m_i x_i / Σ m_i to p(t)."""

    stiffness: float
    target: Trajectory
    mass: np.ndarray
    huber_radius: float | None = None

    _compiled_blocks = True  # accumulate serves the local scheme's blocks too

    def __post_init__(self) -> None:
        if not np.isfinite(self.stiffness) or self.stiffness <= 0:
            raise ShapeError(f"CentroidGoal.stiffness: must be positive, got {self.stiffness}")
        m = as_float_array("CentroidGoal.mass", self.mass, (None,))
        check_positive("CentroidGoal.mass", m)
        object.__setattr__(self, "mass", _keep(m))
        if self.huber_radius is not None and not self.huber_radius > 0:
            raise ShapeError(
                f"CentroidGoal.huber_radius: must be positive, got {self.huber_radius}"
            )

    def evaluate(self, pos: np.ndarray, ctx: FieldContext) -> FieldEval:
        n_rob = self.mass.shape[0]
        pos = _check_pos(pos, n_rob, "CentroidGoal")
        b = pos.shape[0]
        t = _check_t(ctx, b, "CentroidGoal")
        wgt = self.mass / self.mass.sum()  # ∂c/∂x_i = wgt_i I
        c = np.einsum("n,bnd->bd", wgt, pos)
        e = c - self.target.position(t)
        val, ge, he = _huber(e, self.huber_radius)
        k = self.stiffness
        grad = k * wgt[None, :, None] * ge[:, None, :]
        ww = np.outer(wgt, wgt)
        hess = k * ww[None, :, None, :, None] * he[:, None, :, None, :]  # (B, N, 2, N, 2)
        grad_t = None
        if self.target.moving:
            vel = self.target.velocity(t)
            gt = -k * np.einsum("bij,bj->bi", he, vel)
            grad_t = (wgt[None, :, None] * gt[:, None, :]).reshape(b, -1)
        return FieldEval(
            k * val, grad.reshape(b, -1), hess.reshape(b, 2 * n_rob, 2 * n_rob), grad_t
        )

    def kernel_args(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(mass weights, target (B, 2), stiffness, Huber radius) as ``centroid_kernel`` takes them."""
        target = np.ascontiguousarray(self.target.position(t))
        r = -1.0 if self.huber_radius is None else float(self.huber_radius)
        return self.mass / self.mass.sum(), target, float(self.stiffness), r

    def accumulate(self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator) -> None:
        n_rob = self.mass.shape[0]
        pos = _check_pos(pos, n_rob, "CentroidGoal")
        b = pos.shape[0]
        t = _check_t(ctx, b, "CentroidGoal")
        wgt, target, k, r = self.kernel_args(t)
        moving = self.target.moving
        vel = self.target.velocity(t) if moving else target
        gt = acc.grad_t if moving else acc.grad
        head = (pos, wgt, target, k, r, vel, moving)
        extra = (acc.layout.start, acc.layout.members) if isinstance(acc, _BlockAccumulator) else ()
        acc.launch(_kernels.centroid_kernel, _lk.centroid_blocks_kernel, b, head, (gt,), extra)

    def evaluate_blocks(self, pos: np.ndarray, ctx: FieldContext, layout: GroupLayout) -> FieldEval:
        n_rob = self.mass.shape[0]
        pos = _check_pos(pos, n_rob, "CentroidGoal")
        b = pos.shape[0]
        t = _check_t(ctx, b, "CentroidGoal")
        wgt = self.mass / self.mass.sum()
        e = np.einsum("n,bnd->bd", wgt, pos) - self.target.position(t)
        val, ge, he = _huber(e, self.huber_radius)
        k = self.stiffness
        grad = k * wgt[None, :, None] * ge[:, None, :]
        blocks = np.zeros((b, layout.total))
        # the block of group G is k w_G w_Gᵀ ⊗ He: every ordered pair of robots of one group
        p, q = _same_group_pairs(layout)
        blocks[:, layout.entry(p, q)] += k * (wgt[p] * wgt[q])[None, :, None, None] * he[:, None]
        grad_t = None
        if self.target.moving:
            gt = -k * np.einsum("bij,bj->bi", he, self.target.velocity(t))
            grad_t = (wgt[None, :, None] * gt[:, None, :]).reshape(b, -1)
        return FieldEval(k * val, grad.reshape(b, -1), blocks, grad_t)



def _same_group_pairs(layout: GroupLayout) -> tuple[np.ndarray, np.ndarray]:
    """Every ordered pair (p, q) of robots in one group, p = q included (cached per layout)."""
    cache = layout.__dict__.setdefault("_pairs_cache", {})
    if "same" not in cache:
        ps, qs = [], []
        for g in range(layout.num_groups):
            r = layout.group_robots(g)
            ps.append(np.repeat(r, r.size))
            qs.append(np.tile(r, r.size))
        cache["same"] = (np.concatenate(ps), np.concatenate(qs)) if ps else (np.zeros(0, np.int64),) * 2
    return cache["same"]


def _check_geometry(geo: ObstacleGeometry, b: int, n_rob: int):
    """Shapes (B, N, K[, 2]) of the obstacle data, and finite values on the real entries."""
    if _TRUSTED.get():
        return geo.distance, geo.normal, geo.rho, geo.mask
    name = "ObstacleRepulsion: ctx.obstacles"
    dist = as_float_array(f"{name}.distance", geo.distance, (b, n_rob, None), finite=False)
    k = dist.shape[2]
    normal = as_float_array(f"{name}.normal", geo.normal, (b, n_rob, k, 2), finite=False)
    rho = as_float_array(f"{name}.rho", geo.rho, (b, n_rob, k), finite=False)
    mask = np.asarray(geo.mask)
    if mask.shape != (b, n_rob, k):
        raise ShapeError(f"{name}.mask: expected shape {(b, n_rob, k)}, got {mask.shape}")
    mask = mask.astype(bool)
    checks = [
        ("distance", ~np.isfinite(dist)),
        ("normal", ~np.all(np.isfinite(normal), axis=-1)),
        ("rho", np.isnan(rho)),  # rho = inf is a flat face
    ]
    if geo.velocity is not None:
        vel = as_float_array(f"{name}.velocity", geo.velocity, (b, n_rob, k, 2), finite=False)
        checks.append(("velocity", ~np.all(np.isfinite(vel), axis=-1)))
    for field_name, bad in checks:
        bad &= mask
        if np.any(bad):
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            raise NonFiniteError(
                f"{name}.{field_name}: {int(bad.sum())} real (mask True) entries are NaN"
                f"{'' if field_name == 'rho' else ' or inf'}, first at (env, robot, shape) {first}"
            )
    return dist, normal, rho, mask


@dataclass(frozen=True)
class ObstacleRepulsion(FieldTerm):
    """FIRAS repulsion Σ_i Σ_shapes ½η(1/d − 1/d0)², d = distance − radius_i (DESIGN §3).

    Hessian per robot and shape: φ''(d) u uᵀ + φ'(d) (I − u uᵀ)/ρ. Reads
    ``ctx.obstacles``; sums over every shape within d0, so a corridor is a valley. Where the
    geometry carries obstacle velocities ṡ (kinematic shapes), the field is φ(x − s(t)) and
    ∂g/∂t = −(φ'' u uᵀ + φ' (I − u uᵀ)/ρ) ṡ: the law's feed-forward then moves the robots out
    of the way of a moving obstacle as it moves the team after a moving goal.
    """

    eta: float
    d0: float
    radius: np.ndarray
    min_clearance: float = 1e-3

    _compiled_blocks = True  # accumulate serves the local scheme's blocks too

    def __post_init__(self) -> None:
        if not (np.isfinite(self.eta) and self.eta > 0) or not 0 < self.min_clearance < self.d0:
            raise ShapeError(
                f"ObstacleRepulsion: need eta > 0, d0 > 0 and 0 < min_clearance < d0, got "
                f"eta={self.eta}, d0={self.d0}, min_clearance={self.min_clearance}"
            )
        r = as_float_array("ObstacleRepulsion.radius", self.radius, (None,))
        check_positive("ObstacleRepulsion.radius", r, strict=False)
        object.__setattr__(self, "radius", _keep(r))

    def evaluate(self, pos: np.ndarray, ctx: FieldContext) -> FieldEval:
        n_rob = self.radius.shape[0]
        pos = _check_pos(pos, n_rob, "ObstacleRepulsion")
        b = pos.shape[0]
        geo = ctx.obstacles
        if geo is None:
            return FieldEval(
                np.zeros(b), np.zeros((b, 2 * n_rob)), np.zeros((b, 2 * n_rob, 2 * n_rob))
            )
        dist, u, rho, m = _check_geometry(geo, b, n_rob)
        if dist.shape[-1] == 0:
            return FieldEval(
                np.zeros(b), np.zeros((b, 2 * n_rob)), np.zeros((b, 2 * n_rob, 2 * n_rob))
            )
        d = dist - self.radius[None, :, None]
        u = np.where(m[..., None], u, 0.0)  # padding (mask False) may hold anything, even NaN
        p0, p1, p2 = firas(d, self.eta, self.d0, self.min_clearance)
        p0, p1, p2 = np.where(m, p0, 0.0), np.where(m, p1, 0.0), np.where(m, p2, 0.0)
        uu = u[..., :, None] * u[..., None, :]
        inv_rho = np.where(np.isfinite(rho) & m, 1.0 / np.where(rho > 0, rho, np.inf), 0.0)
        blocks = p2[..., None, None] * uu + (p1 * inv_rho)[..., None, None] * (_I2 - uu)
        val = p0.sum(axis=(1, 2))
        grad = np.sum(p1[..., None] * u, axis=2)  # (B, N, 2)
        grad_t = None
        if geo.velocity is not None:  # a translating shape: φ(x − s(t)), ∂g/∂t = −∇²φ ṡ
            w = np.where(m[..., None], np.asarray(geo.velocity, dtype=np.float64), 0.0)
            grad_t = -np.einsum("bnkij,bnkj->bni", blocks, w).reshape(b, -1)
        return FieldEval(val, grad.reshape(b, -1), _block_diag(blocks.sum(axis=2)), grad_t)

    def kernel_args(self) -> tuple[np.ndarray, float, float, float]:
        """(radius, η, d₀, minimum clearance) as ``obstacle_kernel`` takes them."""
        return self.radius, float(self.eta), float(self.d0), float(self.min_clearance)

    def accumulate(self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator) -> None:
        n_rob = self.radius.shape[0]
        pos = _check_pos(pos, n_rob, "ObstacleRepulsion")
        b = pos.shape[0]
        geo = ctx.obstacles
        if geo is None:
            return
        dist, u, rho, m = _check_geometry(geo, b, n_rob)
        if dist.shape[-1] == 0:
            return
        moving = geo.velocity is not None
        vel = np.ascontiguousarray(geo.velocity, dtype=np.float64) if moving else u
        head = (dist, u, rho, np.asarray(m, dtype=bool), *self.kernel_args(), vel, moving)
        acc.launch(_kernels.obstacle_kernel, _lk.obstacle_blocks_kernel, b, head, (acc.grad_t if moving else acc.grad,))

    def evaluate_blocks(self, pos: np.ndarray, ctx: FieldContext, layout: GroupLayout) -> FieldEval:
        n_rob = self.radius.shape[0]
        pos = _check_pos(pos, n_rob, "ObstacleRepulsion")
        b = pos.shape[0]
        geo = ctx.obstacles
        blocks = np.zeros((b, layout.total))
        if geo is None:
            return FieldEval(np.zeros(b), np.zeros((b, 2 * n_rob)), blocks)
        dist, u, rho, m = _check_geometry(geo, b, n_rob)
        if dist.shape[-1] == 0:
            return FieldEval(np.zeros(b), np.zeros((b, 2 * n_rob)), blocks)
        d = dist - self.radius[None, :, None]
        u = np.where(m[..., None], u, 0.0)
        p0, p1, p2 = firas(d, self.eta, self.d0, self.min_clearance)
        p0, p1, p2 = np.where(m, p0, 0.0), np.where(m, p1, 0.0), np.where(m, p2, 0.0)
        uu = u[..., :, None] * u[..., None, :]
        inv_rho = np.where(np.isfinite(rho) & m, 1.0 / np.where(rho > 0, rho, np.inf), 0.0)
        per = p2[..., None, None] * uu + (p1 * inv_rho)[..., None, None] * (_I2 - uu)
        grad_t = None
        if geo.velocity is not None:
            w = np.where(m[..., None], np.asarray(geo.velocity, dtype=np.float64), 0.0)
            grad_t = -np.einsum("bnkij,bnkj->bni", per, w).reshape(b, -1)
        layout.add_robot_blocks(blocks, per.sum(axis=2))
        grad = np.sum(p1[..., None] * u, axis=2)
        return FieldEval(p0.sum(axis=(1, 2)), grad.reshape(b, -1), blocks, grad_t)



@dataclass(frozen=True)
class UniformField(FieldTerm):
    """A uniform force field (wind, current, in-plane gravity): φ = −Σ_i w_i f·x_i, zero Hessian.

    ``force`` (2,) or (B, 2) is per unit weight; ``weights`` (N,) are typically the masses.
    """

    force: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        f = as_float_array("UniformField.force", self.force)
        if f.shape[-1:] != (2,) or f.ndim > 2:
            raise ShapeError(f"UniformField.force: expected (2,) or (B, 2), got {f.shape}")
        object.__setattr__(self, "force", _keep(f))
        object.__setattr__(
            self, "weights", _keep(as_float_array("UniformField.weights", self.weights, (None,)))
        )

    def evaluate(self, pos: np.ndarray, ctx: FieldContext) -> FieldEval:
        n_rob = self.weights.shape[0]
        pos = _check_pos(pos, n_rob, "UniformField")
        b = pos.shape[0]
        f = _bcast("UniformField.force", self.force, (b, 2))
        val = -np.einsum("n,bnd,bd->b", self.weights, pos, f)
        grad = -self.weights[None, :, None] * f[:, None, :]
        return FieldEval(val, grad.reshape(b, -1), np.zeros((b, 2 * n_rob, 2 * n_rob)))

    def evaluate_blocks(self, pos: np.ndarray, ctx: FieldContext, layout: GroupLayout) -> FieldEval:
        n_rob = self.weights.shape[0]
        pos = _check_pos(pos, n_rob, "UniformField")
        b = pos.shape[0]
        f = _bcast("UniformField.force", self.force, (b, 2))
        val = -np.einsum("n,bnd,bd->b", self.weights, pos, f)
        grad = -self.weights[None, :, None] * f[:, None, :]
        return FieldEval(val, grad.reshape(b, -1), np.zeros((b, layout.total)))


# ----------------------------------------------------------------------------- internal fields


@dataclass(frozen=True)
class DisplacementFormation(FieldTerm):
    """½ Σ_(i,j)∈E w_ij |x_j − x_i − s R(α) δ_ij|² (constant Hessian: weighted Laplacian ⊗ I2).

    ``offsets`` δ_ij (E, 2) or (B, E, 2); ``weights`` (E,) or (B, E); ``scale`` s and
    ``rotation`` α scalars or (B,).
    """

    num_robots: int
    edges: np.ndarray
    offsets: np.ndarray
    weights: np.ndarray | float = 1.0
    scale: np.ndarray | float = 1.0
    rotation: np.ndarray | float = 0.0

    _compiled_blocks = True  # accumulate serves the local scheme's blocks too

    def __post_init__(self) -> None:
        e = _edges("DisplacementFormation.edges", self.edges, self.num_robots)
        object.__setattr__(self, "edges", e)
        object.__setattr__(
            self, "offsets", _keep(_per_edge("DisplacementFormation.offsets", self.offsets, len(e), (2,)))
        )
        w = _per_edge("DisplacementFormation.weights", self.weights, len(e))
        check_positive("DisplacementFormation.weights", np.asarray(w), strict=False)
        object.__setattr__(self, "weights", _keep(w))
        for name in ("scale", "rotation"):
            v = as_float_array(f"DisplacementFormation.{name}", getattr(self, name))
            if v.ndim > 1:
                raise ShapeError(
                    f"DisplacementFormation.{name}: expected a scalar or shape (B,), got {v.shape}"
                )
            object.__setattr__(self, name, _keep(v))

    def evaluate(self, pos: np.ndarray, ctx: FieldContext) -> FieldEval:
        pos = _check_pos(pos, self.num_robots, "DisplacementFormation")
        b, n_rob = pos.shape[0], self.num_robots
        i, j = self.edges[:, 0], self.edges[:, 1]
        rot = _rot(_bcast("DisplacementFormation.rotation", self.rotation, (b,)))
        s = _bcast("DisplacementFormation.scale", self.scale, (b,))
        off = _bcast("DisplacementFormation.offsets", self.offsets, (b, len(i), 2))
        target = s[:, None, None] * np.einsum("bij,bej->bei", rot, off)
        w = _bcast("DisplacementFormation.weights", self.weights, (b, len(i)))
        r = pos[:, j] - pos[:, i] - target
        val = 0.5 * np.sum(w * np.sum(r * r, axis=-1), axis=-1)
        ge = w[..., None] * r
        ke = w[..., None, None] * _I2
        return FieldEval(val, _pair_grad(i, j, ge, n_rob), _pair_hessian(i, j, ke, n_rob))

    def accumulate(self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator) -> None:
        pos = _check_pos(pos, self.num_robots, "DisplacementFormation")
        b, ne = pos.shape[0], self.edges.shape[0]
        params = _cached(
            self,
            ("bcast", b),
            lambda: (
                _bcast("DisplacementFormation.offsets", self.offsets, (b, ne, 2)),
                _bcast("DisplacementFormation.weights", self.weights, (b, ne)),
                _bcast("DisplacementFormation.scale", self.scale, (b,)),
                _bcast("DisplacementFormation.rotation", self.rotation, (b,)),
            ),
        )
        acc.launch(_kernels.displacement_kernel, _lk.displacement_blocks_kernel, b, (pos, self.edges, *params))

    def evaluate_blocks(self, pos: np.ndarray, ctx: FieldContext, layout: GroupLayout) -> FieldEval:
        pos = _check_pos(pos, self.num_robots, "DisplacementFormation")
        b, n_rob = pos.shape[0], self.num_robots
        i, j = self.edges[:, 0], self.edges[:, 1]
        rot = _rot(_bcast("DisplacementFormation.rotation", self.rotation, (b,)))
        s = _bcast("DisplacementFormation.scale", self.scale, (b,))
        off = _bcast("DisplacementFormation.offsets", self.offsets, (b, len(i), 2))
        target = s[:, None, None] * np.einsum("bij,bej->bei", rot, off)
        w = _bcast("DisplacementFormation.weights", self.weights, (b, len(i)))
        r = pos[:, j] - pos[:, i] - target
        val = 0.5 * np.sum(w * np.sum(r * r, axis=-1), axis=-1)
        blocks = np.zeros((b, layout.total))
        layout.add_pair_blocks(blocks, i, j, w[..., None, None] * _I2)
        return FieldEval(val, _pair_grad_sparse(i, j, w[..., None] * r, n_rob), blocks)



@dataclass(frozen=True)
class DistanceFormation(FieldTerm):
    """¼ Σ_(i,j)∈E w_ij (|x_j − x_i|² − d_ij²)² (rotation-invariant formation potential)."""

    num_robots: int
    edges: np.ndarray
    distances: np.ndarray
    weights: np.ndarray | float = 1.0

    _compiled_blocks = True  # accumulate serves the local scheme's blocks too

    def __post_init__(self) -> None:
        e = _edges("DistanceFormation.edges", self.edges, self.num_robots)
        object.__setattr__(self, "edges", e)
        d = _per_edge("DistanceFormation.distances", self.distances, len(e))
        check_positive("DistanceFormation.distances", np.asarray(d))
        object.__setattr__(self, "distances", _keep(d))
        w = _per_edge("DistanceFormation.weights", self.weights, len(e))
        check_positive("DistanceFormation.weights", np.asarray(w), strict=False)
        object.__setattr__(self, "weights", _keep(w))

    def evaluate(self, pos: np.ndarray, ctx: FieldContext) -> FieldEval:
        pos = _check_pos(pos, self.num_robots, "DistanceFormation")
        b, n_rob = pos.shape[0], self.num_robots
        i, j = self.edges[:, 0], self.edges[:, 1]
        w = _bcast("DistanceFormation.weights", self.weights, (b, len(i)))
        d = _bcast("DistanceFormation.distances", self.distances, (b, len(i)))
        e = pos[:, j] - pos[:, i]
        q = np.sum(e * e, axis=-1) - d * d
        val = 0.25 * np.sum(w * q * q, axis=-1)
        ge = (w * q)[..., None] * e
        ke = w[..., None, None] * (
            q[..., None, None] * _I2 + 2.0 * e[..., :, None] * e[..., None, :]
        )
        return FieldEval(val, _pair_grad(i, j, ge, n_rob), _pair_hessian(i, j, ke, n_rob))

    def accumulate(self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator) -> None:
        pos = _check_pos(pos, self.num_robots, "DistanceFormation")
        b, ne = pos.shape[0], self.edges.shape[0]
        params = _cached(
            self,
            ("bcast", b),
            lambda: (
                _bcast("DistanceFormation.distances", self.distances, (b, ne)),
                _bcast("DistanceFormation.weights", self.weights, (b, ne)),
            ),
        )
        acc.launch(_kernels.distance_kernel, _lk.distance_blocks_kernel, b, (pos, self.edges, *params))

    def evaluate_blocks(self, pos: np.ndarray, ctx: FieldContext, layout: GroupLayout) -> FieldEval:
        pos = _check_pos(pos, self.num_robots, "DistanceFormation")
        b, n_rob = pos.shape[0], self.num_robots
        i, j = self.edges[:, 0], self.edges[:, 1]
        w = _bcast("DistanceFormation.weights", self.weights, (b, len(i)))
        d = _bcast("DistanceFormation.distances", self.distances, (b, len(i)))
        e = pos[:, j] - pos[:, i]
        q = np.sum(e * e, axis=-1) - d * d
        ke = w[..., None, None] * (q[..., None, None] * _I2 + 2.0 * e[..., :, None] * e[..., None, :])
        blocks = np.zeros((b, layout.total))
        layout.add_pair_blocks(blocks, i, j, ke)
        val = 0.25 * np.sum(w * q * q, axis=-1)
        return FieldEval(val, _pair_grad_sparse(i, j, (w * q)[..., None] * e, n_rob), blocks)



@dataclass(frozen=True)
class RobotRepulsion(FieldTerm):
    """FIRAS repulsion on pairwise clearances d_ij = |x_j − x_i| − r_i − r_j (internal field).

    ``pairs`` (E, 2) defaults to every pair (``None``: the list is built only where a dense
    Hessian is asked for; the group blocks of the local scheme visit only the pairs within
    d0 + r_i + r_j of each other, found on a grid, so a swarm's repulsion costs O(N)).
    """

    radius: np.ndarray
    eta: float
    d0: float
    pairs: np.ndarray | None = None
    min_clearance: float = 1e-3
    _ij: tuple = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        r = as_float_array("RobotRepulsion.radius", self.radius, (None,))
        check_positive("RobotRepulsion.radius", r, strict=False)
        object.__setattr__(self, "radius", _keep(r))
        if not (np.isfinite(self.eta) and self.eta > 0) or not 0 < self.min_clearance < self.d0:
            raise ShapeError(
                f"RobotRepulsion: need eta > 0, d0 > 0 and 0 < min_clearance < d0, got "
                f"eta={self.eta}, d0={self.d0}, min_clearance={self.min_clearance}"
            )
        n = r.shape[0]
        if self.pairs is not None:
            object.__setattr__(self, "pairs", _edges("RobotRepulsion.pairs", self.pairs, n))

    @functools.cached_property
    def pair_list(self) -> np.ndarray:
        """(E, 2) the pairs the term sums over: ``pairs``, or every pair i < j."""
        if self.pairs is not None:
            return self.pairs
        ii, jj = np.triu_indices(self.radius.shape[0], 1)
        out = np.stack([ii, jj], 1).astype(np.intp)
        out.setflags(write=False)
        return out

    def evaluate(self, pos: np.ndarray, ctx: FieldContext) -> FieldEval:
        n_rob = self.radius.shape[0]
        pos = _check_pos(pos, n_rob, "RobotRepulsion")
        i, j = self.pair_list[:, 0], self.pair_list[:, 1]
        e = pos[:, j] - pos[:, i]
        dist = np.sqrt(np.sum(e * e, axis=-1))
        safe = np.where(dist > 0, dist, 1.0)
        u = e / safe[..., None]
        d = dist - self.radius[i] - self.radius[j]
        p0, p1, p2 = firas(d, self.eta, self.d0, self.min_clearance)
        uu = u[..., :, None] * u[..., None, :]
        ke = p2[..., None, None] * uu + (p1 / safe)[..., None, None] * (_I2 - uu)
        ge = p1[..., None] * u
        return FieldEval(p0.sum(-1), _pair_grad(i, j, ge, n_rob), _pair_hessian(i, j, ke, n_rob))

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, float, float, float]:
        """(pairs, radius, η, d₀, minimum clearance) as ``repulsion_kernel`` takes them."""
        return self.pair_list, self.radius, float(self.eta), float(self.d0), float(self.min_clearance)

    def accumulate(self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator) -> None:
        pos = _check_pos(pos, self.radius.shape[0], "RobotRepulsion")
        _jit.pick(_kernels.repulsion_kernel, pos.shape[0])(pos, *self.kernel_args(), acc.val, acc.grad, acc.hess)

    #: pairs evaluated at once by the numpy reference of the blocks (bounds its memory)
    _CHUNK = 1 << 18

    def evaluate_blocks(self, pos: np.ndarray, ctx: FieldContext, layout: GroupLayout) -> FieldEval:
        n_rob = self.radius.shape[0]
        pos = _check_pos(pos, n_rob, "RobotRepulsion")
        b = pos.shape[0]
        val = np.zeros(b)
        grad = np.zeros((b, n_rob, 2))
        blocks = np.zeros((b, layout.total))
        pairs = self.pairs
        if pairs is None:  # every pair within reach (with a margin: FIRAS decides), row by row
            from formation_env.law.neighbours import close_pairs

            reach = self.d0 * (1.0 + 1e-9) + 1e-12
            near = [close_pairs(pos[r], self.radius, reach) for r in range(b)]
            chunks = [np.unique(np.concatenate(near), axis=0)] if b > 1 else near
        else:
            chunks = [pairs[k : k + self._CHUNK] for k in range(0, len(pairs), self._CHUNK)]
        for chunk in chunks:
            if len(chunk) == 0:
                continue
            i, j = chunk[:, 0], chunk[:, 1]
            e = pos[:, j] - pos[:, i]
            dist = np.sqrt(np.sum(e * e, axis=-1))
            near = np.any(dist - self.radius[i] - self.radius[j] < self.d0, axis=0)
            if not np.any(near):  # beyond d0 the FIRAS term is exactly zero
                continue
            i, j, e, dist = i[near], j[near], e[:, near], dist[:, near]
            safe = np.where(dist > 0, dist, 1.0)
            u = e / safe[..., None]
            p0, p1, p2 = firas(dist - self.radius[i] - self.radius[j], self.eta, self.d0, self.min_clearance)
            uu = u[..., :, None] * u[..., None, :]
            ke = p2[..., None, None] * uu + (p1 / safe)[..., None, None] * (_I2 - uu)
            ge = p1[..., None] * u
            val += p0.sum(-1)
            np.add.at(grad, (slice(None), j), ge)
            np.add.at(grad, (slice(None), i), -ge)
            layout.add_pair_blocks(blocks, i, j, ke)
        return FieldEval(val, grad.reshape(b, -1), blocks)

    def accumulate_blocks(
        self, pos: np.ndarray, ctx: FieldContext, acc: _Accumulator, layout: GroupLayout
    ) -> None:
        pos = _check_pos(pos, self.radius.shape[0], "RobotRepulsion")
        pairs = self.pairs if self.pairs is not None else np.zeros((0, 2), dtype=np.intp)
        _jit.pick(_lk.repulsion_blocks_kernel, pos.shape[0])(
            pos, pairs, self.pairs is None, self.radius, float(self.eta), float(self.d0),
            float(self.min_clearance), acc.val, acc.grad, acc.hess, *layout.kernel_args(),
        )  # fmt: skip
