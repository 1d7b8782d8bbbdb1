"""The env core's diagnosis of a new state in one compiled launch (single env, constrained team).

After every step the core diagnoses the new state (DESIGN §4 steps 1–3: obstacle geometry,
fields, span) for the observation and for the next step's direction. Through the generic
layers (``World.geometry``, ``evaluate_fields`` with one kernel per term, ``span_kernel``)
that is five launches and their Python glue, most of a single-env step's diagnosis.
:class:`FusedDiagnose` makes it one launch for the common case: the shipped term kinds
(``GoalAttraction`` and ``CentroidGoal`` with static targets, ``ObstacleRepulsion``,
``RobotRepulsion``, each at most once and in that order), static obstacles on the fast
backend, holonomic constraints on the compiled global law, and a batch below
``_jit.PARALLEL_MIN_ROWS``. The kernel calls the same serial kernels with the same arguments
in the same order, so the diagnosis is the generic one bit for bit (tested); anything else
takes the generic path.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from formation_env import _jit
from formation_env._jit import kernel
from formation_env._records import build
from formation_env.law import _constrained
from formation_env.law import _kernels as _law_kernels
from formation_env.law.fields import (
    CentroidGoal,
    FieldEval,
    GoalAttraction,
    ObstacleGeometry,
    ObstacleRepulsion,
    RobotRepulsion,
)
from formation_env.law.step import Diagnosis, span_diagnosis
from formation_env.world import _kernels as _world_kernels

if TYPE_CHECKING:
    from formation_env.envs.core import FormationCore

# the serial builds the fused kernel calls (numba compiles the calls into it)
_geometry_serial = _world_kernels.geometry_kernel[0]
_goal_serial = _law_kernels.goal_kernel[0]
_centroid_serial = _law_kernels.centroid_kernel[0]
_obstacle_serial = _law_kernels.obstacle_kernel[0]
_repulsion_serial = _law_kernels.repulsion_kernel[0]
_span_serial = _constrained.span_kernel[0]

#: the term kinds the fused kernel evaluates, in the order it adds them
_ORDER = (GoalAttraction, CentroidGoal, ObstacleRepulsion, RobotRepulsion)


def _diagnose_fused(
    pint, pflt, gtab, eparts, disp, rr, influence, has_geo,
    has_goal, g_slots, g_w, g_r,
    has_cent, c_wgt, c_target, c_k, c_r,
    has_obs, o_radius, o_eta, o_d0, o_dmin,
    has_rep, r_pairs, r_radius, r_eta, r_d0, r_dmin,
    pos, mc, hk, hi, hp, curved, mu_floor, tau, rank_tol, qr_first, nchunk, wsize,
    val, grad, hess, h, mu, modes, dim, nu, jac,
):  # fmt: skip
    """``World.geometry`` (static obstacles), the terms' kernels into ``val``, ``grad``, ``hess``
    (zeroed by the caller) and ``span_kernel`` into ``h`` … ``jac``, as the generic path runs
    them. Returns the geometry's distance, normal, ρ and mask (K = 0 without ``has_geo``)."""
    nb, n = pos.shape[0], pos.shape[1]
    if has_geo:
        dist, nrm, rho, mask, _ = _geometry_serial(pint, pflt, gtab, eparts, pos, disp, False, rr, influence)
    else:
        dist = np.zeros((nb, n, 0))
        nrm = np.zeros((nb, n, 0, 2))
        rho = np.zeros((nb, n, 0))
        mask = np.zeros((nb, n, 0), dtype=np.bool_)
    if has_goal:  # a static target: its velocity and ∂g/∂t arguments are placeholders, unread
        _goal_serial(pos, g_slots, g_w, g_r, g_slots[:, 0], False, val, grad, hess, grad)
    if has_cent:
        _centroid_serial(pos, c_wgt, c_target, c_k, c_r, c_target, False, val, grad, hess, grad)
    if has_obs and has_geo and dist.shape[2] > 0:
        _obstacle_serial(dist, nrm, rho, mask, o_radius, o_eta, o_d0, o_dmin, nrm, False, val, grad, hess, grad)
    if has_rep:
        _repulsion_serial(pos, r_pairs, r_radius, r_eta, r_d0, r_dmin, val, grad, hess)
    _span_serial(
        pos, grad, hess, grad, False, mc, hk, hi, hp, curved, mu_floor, tau, rank_tol, qr_first, nchunk, wsize,
        h, mu, modes, dim, nu, jac,
    )  # fmt: skip
    return dist, nrm, rho, mask


diagnose_fused_kernel = kernel(_diagnose_fused)

_NO_2 = np.zeros((1, 1, 2))  # placeholders of the unused terms' array arguments
_NO_1 = np.zeros(1)
_NO_T = np.zeros((1, 2))
_NO_PAIRS = np.zeros((0, 2), dtype=np.int64)


class FusedDiagnose:
    """The core's one-launch diagnosis (module docstring); ``None`` from :meth:`build` where
    the core's configuration is not of the fused kind, and ``None`` from a call where this
    step's terms are not."""

    def __init__(self, core: FormationCore, world=None) -> None:
        model = core.model
        world = core.world if world is None else world
        self._world = world
        self._tab = model._tables
        self._has_geo = core._needs_geometry
        self._world_args = (
            *_world_kernels.pack(world.table), world._element_parts, _world_kernels.NO_DISP,
            world.robot_radius, float(core._obstacle_reach), self._has_geo,
        )  # fmt: skip
        self._terms: tuple | None = None  # the last terms seen, and their kernel arguments
        self._term_args: tuple | None = None

    @staticmethod
    def build(core: FormationCore, world=None) -> FusedDiagnose | None:
        """For the core's batch in its world, or (``world`` given: the core's one-row spawn
        world) for the few rows a reset re-diagnoses, in any batch."""
        from formation_env.world import World

        model = core.model
        rows = world is not None
        world = core.world if world is None else world
        if not (
            core.mode != "shaping"  # φ_int changes with every action there
            and type(world) is World  # not the per-row worlds of procedural layouts
            and world.backend == "fast"
            and not world._motion.moving
            and (rows or core.num_envs < _jit.PARALLEL_MIN_ROWS)
            and model.params.scheme == "global"
            and model.holonomic
            and model._tables is not None
        ):
            return None
        return FusedDiagnose(core, world)

    def _args_of(self, terms: tuple, b: int, t: np.ndarray) -> tuple | None:
        """The kernel's term arguments for ``terms``, or ``None`` if they are not of the fused kind."""
        found: dict[type, object] = {}
        last = -1
        for term in terms:
            kind = type(term)
            if kind not in _ORDER or kind in found or _ORDER.index(kind) < last:
                return None
            if kind in (GoalAttraction, CentroidGoal) and term.target.moving:
                return None
            found[kind] = term
            last = _ORDER.index(kind)
        goal, cent = found.get(GoalAttraction), found.get(CentroidGoal)
        obs, rep = found.get(ObstacleRepulsion), found.get(RobotRepulsion)
        return (
            goal is not None, *(goal.kernel_args(b, t) if goal is not None else (_NO_2, _NO_1, -1.0)),
            cent is not None, *(cent.kernel_args(t) if cent is not None else (_NO_1, _NO_T, 0.0, -1.0)),
            obs is not None, *(obs.kernel_args() if obs is not None else (_NO_1, 0.0, 1.0, 0.0)),
            rep is not None, *(rep.kernel_args() if rep is not None else (_NO_PAIRS, _NO_1, 0.0, 1.0, 0.0)),
        )  # fmt: skip

    @staticmethod
    def _launch(*args):
        """The kernel launch (a phase of its own in ``benchmarks/profile_step.py``)."""
        return _jit.pick(diagnose_fused_kernel, 1)(*args)  # the serial build (one env)

    def __call__(self, pos: np.ndarray, t: np.ndarray, terms: tuple) -> Diagnosis | None:
        """The diagnosis at (``pos`` (B, N, 2) C-contiguous float64, ``t`` (B,)) for ``terms``."""
        if not _constrained.enabled() or self._world.backend != "fast":  # (switched since build)
            return None
        b, n_rob = pos.shape[:2]
        if b >= _jit.PARALLEL_MIN_ROWS:  # the serial build is the generic path's below this
            return None
        if terms is not self._terms:  # (static targets: the arguments hold while the terms do)
            self._terms, self._term_args = terms, self._args_of(terms, b, t)
        targs = self._term_args
        if targs is None:
            return None
        tab = self._tab
        n, k = 2 * n_rob, tab.num_holonomic
        val, grad, hess = np.zeros(b), np.zeros((b, n)), np.zeros((b, n, n))
        h, mu, modes = np.empty((b, n)), np.empty((b, n)), np.empty((b, n, n))
        dim, nu, jac = np.empty(b, dtype=np.int64), np.empty((b, k)), np.empty((b, k, n))
        dist, nrm, rho, mask = self._launch(
            *self._world_args, *targs, np.ascontiguousarray(pos), *tab.span_args, 1, tab.wsize,
            val, grad, hess, h, mu, modes, dim, nu, jac,
        )  # fmt: skip
        geo = build(ObstacleGeometry, dist, nrm, rho, mask, None) if self._has_geo else None
        return span_diagnosis(build(FieldEval, val, grad, hess, None), geo, jac, h, mu, modes, dim, nu)
