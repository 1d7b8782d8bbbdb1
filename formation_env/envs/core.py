"""The batched environment core shared by every front end (PettingZoo, Gymnasium, SB3 VecEnv).

:class:`FormationCore` runs B envs of one scenario with numpy arrays in and out — no
PettingZoo, no dicts. Its state is an immutable :class:`CoreState`; :meth:`FormationCore.step`
and :meth:`FormationCore.reset` return a new one. Randomness comes in as one
``np.random.Generator`` per batch row, so row b's episode does not depend on B.

Per step: decode actions (DESIGN §6) → the law (§4 steps 1–8) → collisions (§4 step 9, the
world) → the field direction at the new state (for observations) → rewards, success, episode
end (§7).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation_env import _jit
from formation_env._records import Deferred, build_deferred
from formation_env._records import build as _build
from formation_env.config import ScenarioConfig
from formation_env.envs import _kernels as _env_kernels
from formation_env.envs import _swarm_kernels
from formation_env.errors import ConfigError, FormationError
from formation_env.law import (
    Diagnosis,
    LawState,
    ObstacleGeometry,
    diagnose,
    lambda_blocks,
    law_step,
)
from formation_env.law import _constrained as _law_constrained
from formation_env.law import _kernels as _law_kernels
from formation_env.law.constraints import holonomic_residuals
from formation_env.law.fields import FieldEval
from formation_env.law.local import robot_curvature
from formation_env.law.neighbours import close_pairs, nearest
from formation_env.law.span import Span
from formation_env.scenario import Scenario, obstacle_specs

__all__ = ["CoreState", "FormationCore", "StepOutput", "observation_layout"]

#: above this many robots the per-row neighbour queries use a grid (O(N log N), same answers)
_LARGE_TEAM = 32

#: names of the reward terms, in the order ``StepOutput.terms`` and the infos' ``reward_<term>`` keys list them
REWARD_TERMS = ("progress", "formation", "collision", "residual", "energy", "success")


@dataclass(frozen=True)
class CoreState:
    """State of B envs. Arrays have a leading batch axis."""

    law: LawState
    goal: np.ndarray  # (B, 2) per-env goal point (path goals: the point at reset)
    steps: np.ndarray  # (B,) int steps taken this episode
    distance: np.ndarray  # (B, N) distance to the target that the progress reward measures
    shift: np.ndarray  # (B, N, 2) current shaping slot offsets (zeros outside shaping mode)
    stiffness: np.ndarray  # (B, N) current shaping stiffness multipliers (ones outside shaping)
    h: np.ndarray  # (B, N, 2) span direction at ``law.pos`` (under the current fields)
    mu: np.ndarray  # (B, m) modal spectrum at ``law.pos``
    local_curv: np.ndarray  # (B, N, 2) eigenvalues of M_i⁻¹ J_ii at ``law.pos``
    diag: Diagnosis | None  # fields, tangent space and span at ``law.pos``, reused by the next step
    success: np.ndarray  # (B,) bool: at the goal and in formation now
    episode_return: np.ndarray  # (B,) team return so far
    reached: np.ndarray | None = None  # (B,) bool: succeeded at some step of this episode
    formation_error: np.ndarray | None = None  # (B, N, 2) at ``law.pos``, when the step computed it
    #: the observation of this state, when the step computed it with the bookkeeping (a one-item
    #: list: the first :meth:`FormationCore.observe` of the state takes it, later ones recompute)
    obs_cache: list | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class StepOutput(Deferred):
    """What one batched step returns besides the new state (``multipliers`` computed when first
    read, as the law's :class:`~formation_env.law.StepInfo` does)."""

    reward: np.ndarray  # (B, N)
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray  # (B,) bool
    terms: dict[str, np.ndarray]  # reward terms, each (B, N), weighted
    holonomic_residual: np.ndarray  # (B,)
    velocity_residual: np.ndarray  # (B,)
    clearance: np.ndarray  # (B, N)
    collisions: np.ndarray  # (B, N) int: obstacle hits + robot contact events + crushes this step
    saturation: np.ndarray  # (B, N)
    formation_error: np.ndarray  # (B, N)
    multipliers: np.ndarray  # (B, k)
    crushed: np.ndarray | None = None  # (B, N) bool: a moving obstacle crushed the robot this step
    contacts: np.ndarray | None = None  # (B, N) int: robot–robot contact events this step


def observation_layout(cfg: ScenarioConfig, num_robots: int) -> list[tuple[str, int]]:
    """Names and sizes of the blocks of one agent's observation, in order."""
    k = (
        num_robots - 1
        if cfg.observation.neighbours == "all"
        else min(int(cfg.observation.neighbours), num_robots - 1)
    )
    blocks = [
        ("slot_error", 2),
        ("goal_offset", 2),
        ("velocity", 2),
        ("heading", 2),
        ("formation_error", 2),
        ("neighbours", 2 * k),
        ("lidar", cfg.observation.lidar.rays),
    ]
    if cfg.observation.spectrum:
        blocks += [("span_direction", 2), ("local_curvature", 2), ("min_mode", 1)]
    return [(name, size) for name, size in blocks if size > 0]


def _eig2(m: np.ndarray) -> np.ndarray:
    """Ascending eigenvalues (..., 2) of symmetric 2×2 matrices (..., 2, 2), in closed form."""
    a, c = m[..., 0, 0], m[..., 1, 1]
    off = 0.5 * (m[..., 0, 1] + m[..., 1, 0])
    mid = 0.5 * (a + c)
    rad = np.hypot(0.5 * (a - c), off)
    return np.stack([mid - rad, mid + rad], -1)


def _put_rows(full: np.ndarray | None, sub: np.ndarray | None, idx: np.ndarray, fill=0.0):
    """``full`` with rows ``idx`` replaced by ``sub``; trailing axis 2 (K) padded to the larger size."""
    if full is None or sub is None:
        return None if full is None and sub is None else _missing_rows(full, sub, idx)
    if full.ndim >= 3 and full.shape[2] != sub.shape[2]:
        k = max(full.shape[2], sub.shape[2])
        full, sub = _pad_k(full, k, fill), _pad_k(sub, k, fill)
    out = full.copy()
    out[idx] = sub
    return out


def _pad_k(a: np.ndarray, k: int, fill) -> np.ndarray:
    if a.shape[2] == k:
        return a
    pad = np.full((a.shape[0], a.shape[1], k - a.shape[2], *a.shape[3:]), fill, dtype=a.dtype)
    return np.concatenate([a, pad], axis=2)


def _missing_rows(full, sub, idx):
    raise FormationError("internal: cannot merge a diagnosis with and without ∂g/∂t")


def _put_modes(full: np.ndarray, sub: np.ndarray, idx: np.ndarray, axis: int, fill) -> np.ndarray:
    """``full`` with rows ``idx`` from ``sub``, the mode axis ``axis`` padded to the larger size."""
    m = max(full.shape[axis], sub.shape[axis])
    out = []
    for a in (full, sub):
        if a.shape[axis] < m:
            pad = list(a.shape)
            pad[axis] = m - a.shape[axis]
            a = np.concatenate([a, np.full(pad, fill, dtype=a.dtype)], axis=axis)
        out.append(a)
    full, sub = out
    full = full.copy()
    full[idx] = sub
    return full


def _merge_diagnosis(full: Diagnosis, sub: Diagnosis, idx: np.ndarray) -> Diagnosis:
    """``full`` with the rows ``idx`` taken from ``sub`` (a diagnosis of just those rows)."""
    f, g = full.fields, sub.fields
    fields = FieldEval(
        _put_rows(f.value, g.value, idx),
        _put_rows(f.grad, g.grad, idx),
        _put_rows(f.hess, g.hess, idx),
        _put_rows(f.grad_t, g.grad_t, idx),
    )
    geo = None
    if full.geometry is not None:
        a, c = full.geometry, sub.geometry
        vel = None
        if a.velocity is not None or c.velocity is not None:
            va = a.velocity if a.velocity is not None else np.zeros_like(a.normal)
            vc = c.velocity if c.velocity is not None else np.zeros_like(c.normal)
            vel = _put_rows(va, vc, idx)
        geo = ObstacleGeometry(
            _put_rows(a.distance, c.distance, idx, np.inf),
            _put_rows(a.normal, c.normal, idx),
            _put_rows(a.rho, c.rho, idx, np.inf),
            _put_rows(a.mask, c.mask, idx, False),
            vel,
        )
    sf, ss = full.span, sub.span
    modes = None
    if sf.modes is not None and ss.modes is not None:
        modes = _put_modes(sf.modes, ss.modes, idx, 2, 0.0)
    span = Span(
        _put_rows(sf.h, ss.h, idx),
        _put_modes(sf.mu, ss.mu, idx, 1, np.nan),
        modes,
        _put_rows(sf.dim, ss.dim, idx),
        _put_rows(sf.field_multipliers, ss.field_multipliers, idx),
    )
    return Diagnosis(fields, geo, _put_rows(full.jac, sub.jac, idx), span)


_NO_TABLES = (np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 5)))


def _signed_log(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log1p(np.abs(x))


class FormationCore:
    """B envs of one scenario.

    Args:
        config: a validated scenario config.
        num_envs: batch size B.
    """

    def __init__(self, config: ScenarioConfig, num_envs: int = 1) -> None:
        if not isinstance(num_envs, int | np.integer) or isinstance(num_envs, bool) or num_envs < 1:
            raise ConfigError(f"num_envs: expected a positive integer, got {num_envs!r}")
        from formation_env.envs._validate import check_goal_clear, check_spawn_near_constraints
        from formation_env.world import World

        self.config = config
        self.scenario = Scenario.from_config(config)
        self.num_envs = int(num_envs)
        sc = self.scenario
        self.num_robots = n = sc.num_robots
        self.model = sc.model
        #: procedural layouts (``config.layout``): the generator, and each row's layout seed and
        #: layout (redrawn at every reset of the row); None for fixed obstacles
        self.procedural = None
        self.layout_seeds = np.full(self.num_envs, -1, dtype=np.int64)
        self.row_layouts: list[Any] = [None] * self.num_envs
        try:
            specs = obstacle_specs(config)
            wc = config.world
            if config.layout is not None:
                from formation_env.envs.procedural import LayoutGenerator
                from formation_env.envs.row_worlds import RowWorlds

                self.procedural = LayoutGenerator(config, sc.slots, sc.nominal_spawn, sc.radius, specs)
                self.world = RowWorlds(
                    self.procedural.base, sc.radius, self.num_envs, skin=wc.skin,
                    robot_contact=wc.robot_contact,
                )  # fmt: skip
                self._spawn_world = self.world.row(0)
            else:
                self.world = World(
                    specs, sc.radius, self.num_envs, skin=wc.skin, robot_contact=wc.robot_contact
                )
                # one row at t = 0 to check spawns (each reset row is drawn on its own)
                self._spawn_world = (
                    self.world
                    if self.num_envs == 1
                    else World(specs, sc.radius, 1, skin=wc.skin, robot_contact=wc.robot_contact)
                )
            check_spawn_near_constraints(config, sc)
            self._spawn_world.check_spawn(sc.nominal_spawn[None], np.zeros(1))
            check_goal_clear(config, sc, self._spawn_world)
        except ConfigError:
            raise
        except FormationError as exc:
            raise ConfigError(f"scenario {config.name!r}: {exc}") from None
        # robots that may slide along a contact: in no constraint, holonomic vehicles
        held = np.zeros(n, dtype=bool)
        for con in (*self.model.holonomic, *self.model.velocity):
            held[list(con.robots)] = True
        self._free_robots = ~held & ~self.model.vehicles.nonholonomic
        rep = config.fields.obstacle
        self._obstacle_reach = (
            rep.d0 if rep is not None else 1.0
        )  # FIRAS influence on the clearance
        self._needs_geometry = bool(config.obstacles or config.layout) and rep is not None
        # the world's own answers need no re-checking by the law: trusted geometry functions for
        # the batch and for one row (partial re-diagnosis at resets)
        self._geo_fn = self._row_geo_fn = None
        if self._needs_geometry:
            # the core's poses and times are float64 (B, N, 2) and (B,) by construction
            self._geo_fn = functools.partial(
                self.world.geometry, influence=self._obstacle_reach, check=False
            )
            self._row_geo_fn = functools.partial(
                self._spawn_world.geometry, influence=self._obstacle_reach, check=False
            )
            self._geo_fn.trusted_output = self._row_geo_fn.trusted_output = True
        # constants of the per-step bookkeeping
        rw = config.reward
        self._reward_weights = np.array(
            [rw.progress, rw.formation, rw.collision, rw.residual, rw.energy, rw.success]
        )
        self._goal_mask = sc.goal_robots > 0
        self._n_goal = float(max(int(self._goal_mask.sum()), 1))
        self._centroid_weights = self.model.mass / self.model.mass.sum()
        self._off_diag = ~np.eye(n, dtype=bool)
        self.mode = config.control.mode
        self.action_dim = 3 if self.mode == "shaping" else 2
        self.layout = observation_layout(config, n)
        self.obs_dim = sum(s for _, s in self.layout)
        self._k_neigh = dict(self.layout).get("neighbours", 0) // 2
        self.state_dim = 8 * n + 3
        self.max_cycles = config.episode.max_cycles
        self._field_cache: tuple[bytes, tuple] | None = None
        # the fused bookkeeping pass (one kernel) covers the global scheme's dense Hessian and the
        # observation's all-pairs neighbours; the local scheme and large teams' grid neighbours
        # take the separate steps (with the kernels on: ``_jit.enabled()`` is checked per step)
        self._fused_book = self.model.params.scheme == "global" and (
            n <= _LARGE_TEAM or config.observation.neighbours == "all"
        )
        # ... and it takes the holonomic residual along when the compiled law has the tables
        self._book_residual = bool(self.model.holonomic) and self.model._tables is not None
        # the new state's diagnosis in one launch where the configuration allows (envs._fused)
        from formation_env.envs._fused import FusedDiagnose

        self._fused_diagnose = FusedDiagnose.build(self) if self._fused_book else None
        # and the few rows a reset re-diagnoses, in the one-row spawn world
        self._fused_reset = FusedDiagnose.build(self, self._spawn_world)
        self._geodesic = None
        if config.reward.progress_metric == "geodesic" and self.procedural is not None:
            from formation_env.envs.geodesic import RowGeodesicFields

            self._geodesic = RowGeodesicFields(self.num_envs)  # one field per row's layout
        elif config.reward.progress_metric == "geodesic":
            from formation_env.envs.geodesic import geodesic_field

            goal = np.asarray(config.goal.point, dtype=np.float64)
            bounds = self._arena_bounds()
            key = (
                config.model_dump_json(include={"obstacles", "robots", "goal", "render", "reward"}),
            )
            self._geodesic = geodesic_field(
                self.world.table,
                goal,
                bounds,
                config.reward.geodesic_resolution,
                0.5 * float(sc.radius.max()),
                key=key,
            )

    # ------------------------------------------------------------------ helpers
    def _arena_bounds(self) -> tuple[float, float, float, float]:
        """The render bounds, or a box around spawn, goal and obstacles with a margin."""
        if self.config.layout is not None:
            return tuple(self.config.layout.arena)
        if self.config.render.bounds is not None:
            return tuple(self.config.render.bounds)
        pts = [
            self.scenario.nominal_spawn,
            np.asarray(self.config.goal.point)[None] + self.scenario.slots,
        ]
        for spec in self.world.obstacles:
            for part in spec.parts():
                pts.append(
                    np.asarray(part.vertices).reshape(-1, 2)
                    + np.array([[-1.0, -1.0], [1.0, 1.0]])[:, None] * part.radius
                )
        allp = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in pts])
        lo, hi = allp.min(axis=0) - 2.0, allp.max(axis=0) + 2.0
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def _progress_distance(
        self, pos: np.ndarray, goal_now: np.ndarray, shift: np.ndarray, euclid: np.ndarray
    ) -> np.ndarray:
        """The distance the progress reward measures: ``euclid``, or the geodesic one around obstacles."""
        if self._geodesic is None:
            return euclid
        if self.config.goal.target == "centroid":
            w = self.model.mass / self.model.mass.sum()
            c = np.einsum("n,bnd->bd", w, pos)
            return np.repeat(self._geodesic.distance(c)[:, None], self.num_robots, axis=1)
        # each robot's own slot offset removed: the distance of its "formation centre" to the goal
        return self._geodesic.distance(pos - self.scenario.slots[None] - shift)

    def geometry(self, pos: np.ndarray, t: np.ndarray) -> ObstacleGeometry | None:
        if not self._needs_geometry:
            return None
        return self.world.geometry(pos, t, self._obstacle_reach)

    def _geometry_fn(self):
        return self._geo_fn

    def _fields(self, goal: np.ndarray, shift: np.ndarray, stiffness: np.ndarray):
        if self.mode == "shaping":
            return self.scenario.fields(goal, shift, stiffness)
        # outside shaping the terms depend on the per-env goals only, which change at resets
        key = goal.tobytes()
        if self._field_cache is None or self._field_cache[0] != key:
            self._field_cache = (key, self.scenario.fields(goal.copy()))
        return self._field_cache[1]

    def _diagnose(self, law: LawState, goal, shift, stiffness, fields=None):
        """h, μ and the per-robot curvature at a state (the observation's local-minimum signal).

        ``fields``: the terms for ``goal``, ``shift``, ``stiffness`` when the caller has them.
        """
        d = diagnose(  # the core's own state: shapes and finiteness hold by construction
            self.model,
            law,
            fields=self._fields(goal, shift, stiffness) if fields is None else fields,
            geometry_fn=self._geometry_fn(),
            check=False,
        )
        return d.h, d.mu, self._curvature(d.fields.hess), d

    def _curvature(self, hess: np.ndarray) -> np.ndarray:
        """(B, N, 2) eigenvalues of each robot's own block M_i⁻¹ J_ii of the Hessian (B, 2N, 2N)."""
        if hess.ndim == 2:  # law.scheme: local: the group blocks J_GG, flat (B, H)
            return robot_curvature(hess, self.model)
        b, n = hess.shape[0], self.num_robots
        if _jit.enabled():
            curv = np.empty((b, n, 2))
            _jit.pick(_law_kernels.block_curvature_kernel, b)(hess, self.model.mass, curv)
            return curv
        hb = hess.reshape(b, n, 2, n, 2)[:, np.arange(n), :, np.arange(n), :].transpose(1, 0, 2, 3)
        return _eig2(hb / self.model.mass[None, :, None, None])

    def _rediagnose(self, state, law, goal, shift, stiff, idx):
        """:meth:`_diagnose` of ``law`` where rows ``idx`` changed: the other rows keep
        ``state``'s diagnosis, which is of the same state (a batch row never depends on another)."""
        b = law.pos.shape[0]
        diag = state.diag
        if diag is None or idx.size * 32 > b or self.mode == "shaping" or self.procedural is not None:
            return self._diagnose(law, goal, shift, stiff)
        # the rows that changed, diagnosed together (each row's arithmetic is its own: the same
        # bits as one row at a time) and merged once; the spawn world answers for any batch
        # (in one launch where the configuration is of the fused kind); the one-row world of
        # moving obstacles or of the pymunk backend answers for one row at a time
        h, curv = state.h.copy(), state.local_curv.copy()
        if self._spawn_world.moving or self._spawn_world.backend != "fast":
            for r in idx:
                sl = slice(r, r + 1)
                row = LawState(law.pos[sl], law.heading[sl], law.t[sl], law.vel[sl])
                fields = self.scenario.fields(goal[sl].copy())
                d = diagnose(self.model, row, fields=fields, geometry_fn=self._row_geo_fn, check=False)
                diag = _merge_diagnosis(diag, d, np.array([r]))
                h[r], curv[r] = d.h[0], self._curvature(d.fields.hess)[0]
            return h, diag.mu, curv, diag
        rows = LawState(law.pos[idx], law.heading[idx], law.t[idx], law.vel[idx])
        fields = self.scenario.fields(goal[idx].copy())
        fused = self._fused_reset if _jit.enabled() else None
        d = fused(rows.pos, rows.t, fields) if fused is not None else None
        if d is None:  # not of the fused kind
            d = diagnose(self.model, rows, fields=fields, geometry_fn=self._row_geo_fn, check=False)
        diag = _merge_diagnosis(diag, d, idx)
        h[idx], curv[idx] = d.h, self._curvature(d.fields.hess)
        return h, diag.mu, curv, diag

    def targets(self, state: CoreState) -> np.ndarray:
        """(B, N, 2) each robot's slot target now (goal + slot + shaping offset)."""
        g = self.scenario.goal_position(state.goal, state.law.t)
        return g[:, None, :] + self.scenario.slots[None] + state.shift

    def _distance(self, pos: np.ndarray, goal_now: np.ndarray, shift: np.ndarray) -> np.ndarray:
        sc = self.scenario
        if self.config.goal.target == "centroid":
            w = self.model.mass / self.model.mass.sum()
            c = np.einsum("n,bnd->bd", w, pos)
            d = np.linalg.norm(c - goal_now, axis=-1)
            return np.repeat(d[:, None], self.num_robots, axis=1)
        return np.linalg.norm(pos - (goal_now[:, None, :] + sc.slots[None] + shift), axis=-1)

    def _team_errors(self, pos, goal_now, shift):
        """Distance to the goal (B, N), formation error (B, N, 2) and its norm (B, N) at once."""
        if not _jit.enabled():
            fe = self.formation_error(pos, shift)
            return self._distance(pos, goal_now, shift), fe, np.linalg.norm(fe, axis=-1)
        b, n = pos.shape[:2]
        dist, fe, fn = np.empty((b, n)), np.empty((b, n, 2)), np.empty((b, n))
        _jit.pick(_env_kernels.team_kernel, b)(
            pos,
            goal_now,
            self.scenario.slots,
            shift,
            self.config.goal.target == "centroid",
            self._centroid_weights,
            dist,
            fe,
            fn,
        )
        return dist, fe, fn

    def formation_error(self, pos: np.ndarray, shift: np.ndarray) -> np.ndarray:
        """(B, N, 2) each robot's offset from its slot in the formation centred on the team's centroid."""
        slots = self.scenario.slots[None] + shift
        return (pos - pos.mean(axis=1, keepdims=True)) - (slots - slots.mean(axis=1, keepdims=True))

    # ------------------------------------------------------------------ reset
    def initial_state(
        self, rngs: list[np.random.Generator], goals: Mapping[int, np.ndarray] | None = None
    ) -> CoreState:
        """A fresh state with every row reset from its generator (``goals`` as in :meth:`reset`)."""
        b, n = self.num_envs, self.num_robots
        zeros = np.zeros((b, n, 2))
        law = LawState.at_rest(np.zeros((b, n, 2)))
        blank = CoreState(
            law,
            np.zeros((b, 2)),
            np.zeros(b, dtype=np.int64),
            np.zeros((b, n)),
            zeros,
            np.ones((b, n)),
            zeros,
            np.zeros((b, 0)),
            zeros,
            None,
            np.zeros(b, dtype=bool),
            np.zeros(b),
        )
        return self.reset(blank, np.ones(b, dtype=bool), rngs, goals)

    def _draw_layout(self, b: int, rng: np.random.Generator) -> None:
        """Row ``b``'s new procedural layout: a seed from ``rng`` in the config's split, its
        obstacles in the row's world and, for the geodesic reward, its distance field."""
        from formation_env.envs.procedural import draw_layout_seed

        seed = draw_layout_seed(rng, self.config.layout.split)
        self._set_layout(b, seed, self.procedural.generate(seed))

    def _draw_layouts(self, idx: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """:meth:`_draw_layout` of rows ``idx``, each from its own generator ``rngs[b]`` (which
        then gives the row's start, as one row alone would draw it): the seeds first, the
        layouts in one :meth:`LayoutGenerator.generate_many` (the same layouts, with the
        free-path checks of all rows in one launch)."""
        from formation_env.envs.procedural import draw_layout_seed

        seeds = [draw_layout_seed(rngs[b], self.config.layout.split) for b in idx]
        for b, seed, layout in zip(idx, seeds, self.procedural.generate_many(seeds), strict=True):
            self._set_layout(b, seed, layout)

    def _set_layout(self, b: int, seed: int, layout) -> None:
        world = self.world.set_row(b, self.procedural.base + layout.specs)
        self.layout_seeds[b] = seed
        self.row_layouts[b] = layout
        if self._geodesic is not None:
            from formation_env.envs.geodesic import geodesic_field

            self._geodesic.set_row(
                b,
                geodesic_field(
                    world.table,
                    np.asarray(self.config.goal.point, dtype=np.float64),
                    self._arena_bounds(),
                    self.config.reward.geodesic_resolution,
                    0.5 * float(self.scenario.radius.max()),
                ),
            )

    def _draw_goal(self, rng: np.random.Generator, goal_point: np.ndarray | None) -> np.ndarray:
        """A new episode's goal point (2,): drawn from ``rng`` for region goals even where
        ``goal_point`` replaces it (the spawn drawn next stays the seed's)."""
        g = self.config.goal
        if g.type == "region":
            r = g.region
            goal = np.array([rng.uniform(r[0], r[2]), rng.uniform(r[1], r[3])])
        elif g.type == "path":
            goal = self.scenario.trajectory.position(np.zeros(1))[0]
        else:
            goal = np.asarray(g.point, dtype=np.float64)
        if goal_point is not None:
            goal = np.asarray(goal_point, dtype=np.float64)
        return goal

    def _draw_spawn(self, rng: np.random.Generator) -> np.ndarray:
        """One candidate start (N, 2) around the nominal spawn, before projection."""
        sp = self.config.robots.spawn
        shift = rng.uniform(-1.0, 1.0, 2) * np.asarray(sp.center_jitter)
        jitter = rng.uniform(-sp.jitter, sp.jitter, (self.num_robots, 2))
        return self.scenario.nominal_spawn + shift + jitter

    @staticmethod
    def _no_spawn(last_err: FormationError | None) -> ConfigError:
        return ConfigError(
            "robots.spawn: no collision-free start found in 100 draws around the nominal spawn"
            + (f" ({last_err})" if last_err else "")
        )

    def _draw_heading(self, rng: np.random.Generator, goal: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """The headings (N,) of one start ``pos`` (N, 2): :meth:`_draw_headings` for one row."""
        return self._draw_headings([0], [rng], goal[None], pos[None])[0]

    def _draw_headings(self, idx, rngs, goal: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """The headings (K, N) of rows ``idx`` (goals (K, 2), starts (K, N, 2)): ``spawn.heading``
        plus its jitter, each row drawing from its own generator ``rngs[b]`` what it draws alone
        (the arithmetic is elementwise: a row gets the same bits in any batch)."""
        sp = self.config.robots.spawn
        k, n = pos.shape[:2]
        rand = sp.heading == "random"
        if sp.heading == "goal":
            d = goal - pos.mean(axis=1)
            heading = np.repeat(np.arctan2(d[:, 1], d[:, 0])[:, None], n, axis=1)
        elif rand:
            heading = np.empty((k, n))
        else:
            heading = np.broadcast_to(np.asarray(sp.heading, dtype=np.float64), (k, n))
        jitter = np.empty((k, n))
        for j, b in enumerate(idx):
            if rand:
                heading[j] = rngs[b].uniform(-np.pi, np.pi, n)
            jitter[j] = rngs[b].uniform(-1.0, 1.0, n)
        return heading + jitter * sp.heading_jitter

    def _rows_apart(self, pos: np.ndarray) -> np.ndarray:
        """(K,) :meth:`_robots_apart` of each start (K, N, 2)."""
        if self.num_robots > _LARGE_TEAM or len(pos) == 0:
            return np.array([self._robots_apart(p) for p in pos], dtype=bool)
        r = self.scenario.radius
        d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) - (r[:, None] + r[None])
        d[:, np.arange(self.num_robots), np.arange(self.num_robots)] = np.inf
        return np.all(d > 0, axis=(1, 2))

    def _sample_rows(
        self, idx: np.ndarray, rngs: list[np.random.Generator], goals: Mapping[int, np.ndarray] | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_sample_row` for rows ``idx`` of a fixed world at once: every row draws from
        its own generator what it draws alone (goal, candidate starts until one is feasible and
        clear, heading), and the candidates of all rows are projected and checked together
        (each row's arithmetic is its own), so the starts are the same bit for bit."""
        k, n = len(idx), self.num_robots
        goal = np.empty((k, 2))
        pos = np.empty((k, n, 2))
        for j, b in enumerate(idx):
            goal[j] = self._draw_goal(rngs[b], None if goals is None else goals.get(int(b)))
        pending = np.arange(k)
        last_bad: list[np.ndarray | None] = [None] * k  # each row's last infeasible candidate
        tol = 1e3 * self.model.params.projection_tol
        for _ in range(100):
            cand = np.stack([self._draw_spawn(rngs[idx[j]]) for j in pending])
            proj = cand
            feasible = np.ones(len(pending), dtype=bool)
            if self.model.holonomic:
                res = self.model.project(cand)
                proj = res.pos
                feasible = ~(res.residual > tol)  # feasible_start's test
                for q in np.flatnonzero(~feasible):
                    last_bad[pending[q]] = cand[q]
            sw = self._spawn_world  # one row: a batch of them unchecked where it can answer it
            if sw.backend == "fast" and _jit.enabled() and not sw.moving:
                clear = sw.clearance(proj, np.zeros(len(pending)), check=False)
            else:
                clear = np.concatenate([sw.clearance(p[None], np.zeros(1)) for p in proj])
            ok = feasible & np.all(clear > 1e-3, axis=1)
            ok[ok] = self._rows_apart(proj[ok])
            pos[pending[ok]] = proj[ok]
            pending = pending[~ok]
            if len(pending) == 0:
                break
        else:  # with the error feasible_start raises for the row's last infeasible candidate
            err = None
            if last_bad[pending[0]] is not None:
                try:
                    self.model.feasible_start(last_bad[pending[0]][None])
                except FormationError as exc:
                    err = exc
            raise self._no_spawn(err)
        return pos, self._draw_headings(idx, rngs, goal, pos), goal

    def _sample_row(
        self, rng: np.random.Generator, goal_point: np.ndarray | None = None, b: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        spawn_world = self._spawn_world if self.procedural is None or b is None else self.world.row(b)
        goal = self._draw_goal(rng, goal_point)
        last_err: FormationError | None = None
        for _ in range(100):
            pos = self._draw_spawn(rng)
            try:
                pos = self.model.feasible_start(pos[None])[0]
            except FormationError as exc:
                last_err = exc
                continue
            clear = spawn_world.clearance(pos[None], np.zeros(1))[0]
            if np.all(clear > 1e-3) and self._robots_apart(pos):
                break
        else:
            raise self._no_spawn(last_err)
        return pos, self._draw_heading(rng, goal, pos), goal

    def _robots_apart(self, pos: np.ndarray) -> bool:
        r = self.scenario.radius
        if self.num_robots > _LARGE_TEAM:  # O(N log N): no N × N distance matrix
            return close_pairs(pos, r).shape[0] == 0
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) - (r[:, None] + r[None])
        np.fill_diagonal(d, np.inf)
        return bool(np.all(d > 0))

    def reset(
        self,
        state: CoreState,
        rows: np.ndarray,
        rngs: list[np.random.Generator],
        goals: Mapping[int, np.ndarray] | None = None,
    ) -> CoreState:
        """Reset the rows where ``rows`` (B,) is True, each from ``rngs[b]``; other rows are kept.

        ``goals`` maps a row to the goal point (2,) [m] its new episode uses instead of the
        config's (point and region goals; the API layer checks it): the spawn is the one the
        row's generator gives anyway.
        """
        rows = np.asarray(rows, dtype=bool)
        idx = np.flatnonzero(rows)
        if idx.size == 0:
            return state
        pos = state.law.pos.copy()
        heading = state.law.heading.copy()
        t = state.law.t.copy()
        vel = state.law.vel.copy()
        goal = state.goal.copy()
        own = len({id(rngs[b]) for b in idx}) == idx.size  # every row its own generator
        if self.procedural is None and own:
            pos[idx], heading[idx], goal[idx] = self._sample_rows(idx, rngs, goals)
        else:  # a layout per row, or rows sharing a generator: one row after the other
            batched = self.procedural is not None and own
            if batched:  # the layouts first, in one batch (each row's generator then draws its start)
                self._draw_layouts(idx, rngs)
            for b in idx:
                if self.procedural is not None and not batched:
                    self._draw_layout(b, rngs[b])  # drawn for the configured goal
                pos[b], heading[b], goal[b] = self._sample_row(
                    rngs[b], None if goals is None else goals.get(int(b)), b
                )
        t[idx] = 0.0
        vel[idx] = 0.0
        shift = state.shift.copy()
        shift[rows] = 0.0
        stiff = state.stiffness.copy()
        stiff[rows] = 1.0
        law = LawState(pos, heading, t, vel)
        h, mu, curv, geo = self._rediagnose(state, law, goal, shift, stiff, idx)
        keep = ~rows
        steps = np.where(keep, state.steps, 0)
        goal_now = self.scenario.goal_position(goal, t)
        distance = self._progress_distance(
            pos, goal_now, shift, self._distance(pos, goal_now, shift)
        )
        distance = np.where(rows[:, None], distance, state.distance)
        success = np.where(keep, state.success, False)
        reached = np.where(keep, state.reached if state.reached is not None else False, False)
        ret = np.where(keep, state.episode_return, 0.0)
        return CoreState(
            law, goal, steps, distance, shift, stiff, h, mu, curv, geo, success, ret, reached
        )

    # ------------------------------------------------------------------ step
    def decode(self, actions: np.ndarray) -> dict[str, Any]:
        """Map actions (B, N, A) in [-1, 1] to the law's inputs (DESIGN §6)."""
        c = self.config.control
        if self.mode == "lambda" and _jit.enabled():
            lam = np.empty((*actions.shape[:2], 2, 2))
            _jit.pick(_law_kernels.lambda_kernel, actions.shape[0])(
                actions, float(c.sigma_max), float(c.alpha_max), lam
            )
            return {"lam": lam}
        a = np.clip(actions, -1.0, 1.0)
        if self.mode == "lambda":
            sigma = np.where(a[..., 0] >= 0, 1.0 + a[..., 0] * (c.sigma_max - 1.0), 1.0 + a[..., 0])
            return {"lam": lambda_blocks(sigma, a[..., 1] * c.alpha_max)}
        if self.mode == "shaping":
            return {
                "shift": a[..., :2] * c.offset_max,
                "stiffness": np.exp(a[..., 2] * c.log_stiffness_max),
            }
        return {"vel_override": a * self.config.law.v_max}

    def step(self, state: CoreState, actions: np.ndarray) -> tuple[CoreState, StepOutput]:
        """Advance every row by one step. ``actions`` (B, N, A) must be finite (the API layer checks)."""
        cfg = self.config
        sc = self.scenario
        dec = self.decode(actions)
        shift, stiff = state.shift, state.stiffness
        if self.mode == "shaping":
            shift, stiff = dec["shift"], dec["stiffness"]
        fields = self._fields(state.goal, shift, stiff)
        old = state.law
        reuse = state.diag if self.mode != "shaping" else None  # shaping changes φ_int, so h too
        new, info = law_step(  # decoded actions are finite (checked by the API layer) and shaped
            self.model,
            old,
            lam=dec.get("lam"),
            vel_override=dec.get("vel_override"),
            fields=fields if type(fields) is tuple else tuple(fields),
            geometry_fn=self._geometry_fn(),
            diagnosis=reuse,
            check=False,
        )
        res = self.world.resolve(
            old.pos, new.pos, old.t, new.t, self.model.groups, self.model.project,
            free=self._free_robots, check=False, clearance=True,
        )  # fmt: skip
        pos = res.pos
        hit = res.collided
        vel = (pos - old.pos) / self.model.params.dt
        law = _build(LawState, pos, new.heading, new.t, vel)
        jit = self._fused_book and _jit.enabled()
        hol_in_kernel = jit and self._book_residual and _law_constrained.enabled()
        hol_res = None if hol_in_kernel else self._holonomic_residual(pos)
        if jit:  # the robots' own curvature comes with the bookkeeping below
            fused = self._fused_diagnose
            geo = fused(pos, law.t, fields) if fused is not None else None
            if geo is None:  # not of the fused kind (or the compiled law switched off)
                geo = diagnose(self.model, law, fields=fields, geometry_fn=self._geo_fn, check=False)
            h, mu = geo.h, geo.span.mu
        else:
            h, mu, curv, geo = self._diagnose(law, state.goal, shift, stiff, fields)
        # collisions of the step: obstacle hits, robot–robot contact events (pairs that met and
        # stopped or slid; with world.robot_contact "off", overlaps at the end) and crushes
        if self.world.robot_contact == "off":
            contacts = self.world.robot_contacts(pos)
        else:
            contacts = res.contacts
        robot_contacts = contacts
        quick = res.clearance is not None  # the world's free-run answer: nobody stopped, met or was crushed
        if not quick:
            contacts = contacts + res.crushed  # a crushed robot counts one collision more
        goal_now = sc.goal_position(state.goal, law.t)
        clearance = res.clearance if res.clearance is not None else self.world.clearance(pos, law.t, check=False)
        before = state.reached if state.reached is not None else np.zeros(self.num_envs, bool)
        obs_cache = None
        if jit:  # team errors, rewards, curvature, episode ends and the new observation in one pass
            book = self._bookkeeping(
                law, goal_now, shift, state.distance, hit, contacts, hol_res, info.velocity_residual,
                actions, before, state.episode_return, h, geo.fields.hess, mu, state.steps,
            )  # fmt: skip
            (collisions, dist, ferr_vec, ferr, pdist, terms, reward, success, ret, curv, obs, hol_res, steps,
             terminated, truncated, reached) = book  # fmt: skip
            obs_cache = [obs]
        else:
            collisions = hit.astype(np.int64) + contacts
            dist, ferr_vec, ferr = self._team_errors(pos, goal_now, shift)
            pdist = self._progress_distance(pos, goal_now, shift, dist)
            hol_vel = hol_res + info.velocity_residual
            terms, reward, success, ret, collided_any = self._rewards(
                dist,
                pdist,
                state.distance,
                ferr,
                collisions,
                hol_vel,
                actions,
                before,
                state.episode_return,
            )
            steps = state.steps + 1
            terminated = (success & cfg.episode.terminate_on_success) | (
                collided_any & cfg.episode.terminate_on_collision
            )
            truncated = (steps >= self.max_cycles) & ~terminated
            reached = before | success
        if cfg.episode.terminate_on_crush and not quick:
            crush_end = np.any(res.crushed, axis=1)
            terminated = terminated | crush_end
            truncated = truncated & ~crush_end
        new_state = _build(
            CoreState,
            law,
            state.goal,
            steps,
            pdist,
            shift,
            stiff,
            h,
            mu,
            curv,
            geo,
            success,
            ret,
            reached,
            ferr_vec,
            obs_cache,
        )
        out = build_deferred(
            StepOutput, {"multipliers": lambda: info.multipliers}, reward, terminated, truncated, terms, hol_res,
            info.velocity_residual, clearance, collisions, info.saturation, ferr, None, res.crushed, robot_contacts,
        )  # fmt: skip
        return new_state, out

    def _holonomic_residual(self, pos: np.ndarray) -> np.ndarray:
        """max |c(X)| (B,) of the holonomic constraints at ``pos`` (zeros without any)."""
        model = self.model
        if not model.holonomic:
            return np.zeros(pos.shape[0])
        if _law_constrained.enabled() and model._tables is not None:
            tab = model._tables
            out = np.empty(pos.shape[0])
            _jit.pick(_law_constrained.residual_kernel, pos.shape[0])(pos, tab.hk, tab.hi, tab.hp, out)
            return out
        return np.max(np.abs(holonomic_residuals(model.holonomic, pos)), axis=1)

    def _bookkeeping(
        self, law, goal_now, shift, prev, hit, contacts, hol_res, vel_res, actions, before, ret_prev, h, hess, mu,
        steps_prev,
    ):  # fmt: skip
        """:meth:`_team_errors`, :meth:`_progress_distance`, :meth:`_rewards`, :meth:`_curvature`,
        the episode ends and :meth:`observe` of the new state in one compiled pass
        (``envs._kernels.bookkeeping_kernel``; the same per-row code, so the same results bit for
        bit), with the holonomic residual too when ``hol_res`` is ``None`` (the compiled law's
        tables). Returns (collisions, dist, formation error vector, its norm, progress distance,
        terms, reward, success, return, curvature, observation, holonomic residual, steps,
        terminated, truncated, reached)."""
        cfg, rw = self.config, self.config.reward
        pos = law.pos
        b, n = pos.shape[:2]
        hol_kernel = hol_res is None
        tab = self.model._tables if hol_kernel else None
        hk, hi, hp = (tab.hk, tab.hi, tab.hp) if hol_kernel else _NO_TABLES
        hol = np.empty(b) if hol_kernel else hol_res
        pdist_in = prev  # a placeholder of the right type unless the distance is geodesic
        has_pdist = self._geodesic is not None
        if has_pdist:  # the geodesic progress distance does not need the straight one
            pdist_in = np.ascontiguousarray(self._progress_distance(pos, goal_now, shift, None), dtype=np.float64)
        lid = cfg.observation.lidar
        rays = (
            self.world.lidar(pos, law.heading, law.t, lid.rays, lid.range, lid.fov, lid.include_robots)
            if lid.rays > 0
            else pos
        )
        # the outputs, a few blocks split into views (each C-contiguous): a step's allocations
        # are a good part of its time at one env
        coll_i = np.empty((b, n), dtype=np.int64)
        dist, ferr_norm, pdist, coll, reward = np.empty((5, b, n))
        ferr, curv = np.empty((2, b, n, 2))
        hol_vel, ret = np.empty((2, b))
        terms = np.empty((len(REWARD_TERMS), b, n))
        success, first, hit_any, terminated, truncated, reached = np.empty((6, b), dtype=bool)
        obs = np.empty((b, n, self.obs_dim), dtype=np.float32)
        steps = np.empty(b, dtype=np.int64)
        ep = cfg.episode
        _jit.pick(_env_kernels.bookkeeping_kernel, b)(
            pos, goal_now, self.scenario.slots, shift, cfg.goal.target == "centroid", self._centroid_weights,
            pdist_in, has_pdist, prev, self._goal_mask, coll_i, hit, contacts, hol_kernel, hk, hi, hp, hol, vel_res,
            actions,
            before, float(cfg.goal.tolerance), float(cfg.episode.formation_tolerance),
            bool(self.scenario.has_formation_field), self._reward_weights, bool(rw.shared), self._n_goal,
            ret_prev, law.vel, law.heading, self._k_neigh, cfg.observation.neighbours != "all", rays, lid.rays,
            h, hess, self.model.mass, np.ascontiguousarray(mu), bool(cfg.observation.spectrum),
            float(cfg.observation.clip), steps_prev, int(self.max_cycles), bool(ep.terminate_on_success),
            bool(ep.terminate_on_collision), dist, ferr, ferr_norm, pdist, coll, hol_vel, terms, reward, success,
            first, ret, hit_any, curv, obs, steps, terminated, truncated, reached, _jit.nchunk(b),
        )  # fmt: skip
        return (
            coll_i, dist, ferr, ferr_norm, pdist, dict(zip(REWARD_TERMS, terms)), reward, success, ret, curv,
            obs, hol, steps, terminated, truncated, reached,
        )  # fmt: skip

    def _rewards(self, dist, pdist, prev, ferr, collisions, hol_vel, actions, before, ret_prev):
        """Weighted reward terms (dict of (B, N)), their sum (B, N), success (B,), the team
        return so far (B,) and whether any robot collided (B,) (DESIGN §7).

        Success: the attracted robots within ``goal.tolerance`` of their targets and, where a
        formation field holds the shape, the formation error below its tolerance. The success
        bonus is paid once per episode (``before``: reached at an earlier step).
        """
        if not _jit.enabled():
            return self._rewards_numpy(
                dist, pdist, prev, ferr, collisions, hol_vel, actions, before, ret_prev
            )
        cfg, rw = self.config, self.config.reward
        b, n = dist.shape
        terms = np.empty((len(REWARD_TERMS), b, n))
        reward = np.empty((b, n))
        success = np.empty(b, dtype=bool)
        first = np.empty(b, dtype=bool)
        ret = np.empty(b)
        hit = np.empty(b, dtype=bool)
        _jit.pick(_env_kernels.reward_kernel, b)(
            dist,
            pdist,
            prev,
            self._goal_mask,
            ferr,
            collisions.astype(np.float64),
            hol_vel,
            actions,
            before,
            float(cfg.goal.tolerance),
            float(cfg.episode.formation_tolerance),
            bool(self.scenario.has_formation_field),
            self._reward_weights,
            bool(rw.shared),
            self._n_goal,
            ret_prev,
            terms,
            reward,
            success,
            first,
            ret,
            hit,
        )
        return dict(zip(REWARD_TERMS, terms)), reward, success, ret, hit

    def _rewards_numpy(
        self, dist, pdist, prev, ferr, collisions, hol_vel, actions, before, ret_prev
    ):
        """The numpy reference of :meth:`_rewards`."""
        cfg, sc, rw = self.config, self.scenario, self.config.reward
        g = sc.goal_robots > 0
        at_goal = np.max(np.where(g[None], dist, 0.0), axis=1) < cfg.goal.tolerance
        in_form = (
            np.max(ferr, axis=1) < cfg.episode.formation_tolerance
            if sc.has_formation_field
            else np.ones(self.num_envs, bool)
        )
        success = at_goal & in_form
        first_success = success & ~before  # the bonus is paid once per episode
        energy = np.sum(np.clip(actions, -1, 1) ** 2, axis=-1)
        prog_i = np.where(g[None], prev - pdist, 0.0)
        terms_i = {
            "progress": rw.progress * prog_i,
            "formation": -rw.formation * ferr,
            "collision": -rw.collision * collisions,
            "residual": -rw.residual * np.repeat(hol_vel[:, None], self.num_robots, 1),
            "energy": -rw.energy * energy,
            "success": rw.success
            * np.repeat(first_success[:, None].astype(float), self.num_robots, 1),
        }
        if rw.shared:
            n_goal = max(int(g.sum()), 1)
            team = {}
            for k, v in terms_i.items():
                if k == "progress":
                    team[k] = v.sum(axis=1) / n_goal
                elif k in ("residual", "success"):
                    team[k] = v[:, 0]
                else:
                    team[k] = v.mean(axis=1)
            terms = {k: np.repeat(v[:, None], self.num_robots, 1) for k, v in team.items()}
        else:
            terms = terms_i
        reward = sum(terms.values())
        ret = ret_prev + reward.mean(axis=1)
        return terms, reward, success, ret, np.any(collisions > 0, axis=1)

    # ------------------------------------------------------------------ observations
    @property
    def observes_rows(self) -> bool:
        """Whether :meth:`observe` can take a subset of rows (not with lidar: the world casts for all)."""
        return self.config.observation.lidar.rays == 0

    def observe(self, state: CoreState, rows: np.ndarray | None = None) -> np.ndarray:
        """Observations (B, N, obs_dim) float32; the layout is :func:`observation_layout`.

        ``rows`` (indices, only where :attr:`observes_rows`): observe just those rows.
        """
        cfg = self.config
        if rows is None and state.obs_cache:
            return state.obs_cache.pop()
        if rows is not None:
            if not self.observes_rows:
                raise FormationError("observe: rows need observation.lidar.rays == 0")
            law = state.law
            state = CoreState(
                LawState(law.pos[rows], law.heading[rows], law.t[rows], law.vel[rows]),
                state.goal[rows],
                state.steps[rows],
                state.distance[rows],
                state.shift[rows],
                state.stiffness[rows],
                state.h[rows],
                state.mu[rows],
                state.local_curv[rows],
                None,
                state.success[rows],
                state.episode_return[rows],
            )
        if not _jit.enabled():
            return self._observe_numpy(state)
        law = state.law
        pos = law.pos
        b, n = pos.shape[:2]
        goal_now = self.scenario.goal_position(state.goal, law.t)
        fe = state.formation_error
        if fe is None:
            fe = self._team_errors(pos, goal_now, state.shift)[1]
        lid = cfg.observation.lidar
        rays = (
            self.world.lidar(
                pos, law.heading, law.t, lid.rays, lid.range, lid.fov, lid.include_robots
            )
            if lid.rays > 0
            else pos
        )
        out = np.empty((b, n, self.obs_dim), dtype=np.float32)
        spectrum = bool(cfg.observation.spectrum)
        mu_min = np.nan_to_num(state.mu[:, 0]) if state.mu.shape[1] else np.zeros(b)
        if n > _LARGE_TEAM and cfg.observation.neighbours != "all":  # neighbours on a grid
            nbr = nearest(pos, self._k_neigh) if self._k_neigh else np.zeros((b, n, 0), np.int64)
            _jit.pick(_swarm_kernels.observe_nbr_kernel, b)(
                pos, goal_now, self.scenario.slots, state.shift, law.vel, law.heading, fe, nbr,
                rays, lid.rays, state.h, state.local_curv, mu_min, spectrum,
                float(cfg.observation.clip), out, _jit.nchunk(b),
            )  # fmt: skip
            return out
        _jit.pick(_env_kernels.observe_kernel, b)(
            pos,
            goal_now,
            self.scenario.slots,
            state.shift,
            law.vel,
            law.heading,
            fe,
            self._k_neigh,
            cfg.observation.neighbours != "all",
            rays,
            lid.rays,
            state.h,
            state.local_curv,
            mu_min,
            spectrum,
            float(cfg.observation.clip),
            out,
            _jit.nchunk(b),
        )
        return out

    def _observe_numpy(self, state: CoreState) -> np.ndarray:
        """The numpy reference of :meth:`observe` (all rows of ``state``)."""
        cfg = self.config
        law = state.law
        pos = law.pos
        b, n = pos.shape[:2]
        goal_now = self.scenario.goal_position(state.goal, law.t)
        out = np.empty((b, n, self.obs_dim))
        out[..., 0:2] = pos - (goal_now[:, None, :] + self.scenario.slots[None] + state.shift)
        out[..., 2:4] = pos - goal_now[:, None, :]
        out[..., 4:6] = law.vel
        out[..., 6] = np.cos(law.heading)
        out[..., 7] = np.sin(law.heading)
        fe = state.formation_error
        out[..., 8:10] = self._team_errors(pos, goal_now, state.shift)[1] if fe is None else fe
        col = 10
        k = self._k_neigh
        if k > 0 and n > _LARGE_TEAM and cfg.observation.neighbours != "all":  # O(N) memory
            nbr = nearest(pos, k)
            rel = np.take_along_axis(pos[:, None, :, :], nbr[..., None], axis=2) - pos[:, :, None, :]
            out[..., col : col + 2 * k] = rel.reshape(b, n, 2 * k)
            col += 2 * k
        elif k > 0:
            rel = pos[:, None, :, :] - pos[:, :, None, :]  # rel[b, i, j] = x_j − x_i
            rel = rel[:, self._off_diag].reshape(b, n, n - 1, 2)
            if cfg.observation.neighbours != "all":
                d = np.linalg.norm(rel, axis=-1)
                order = np.argsort(d, axis=-1, kind="stable")[..., :k]
                rel = np.take_along_axis(rel, order[..., None], axis=2)
            out[..., col : col + 2 * k] = rel.reshape(b, n, 2 * k)
            col += 2 * k
        lid = cfg.observation.lidar
        if lid.rays > 0:
            out[..., col : col + lid.rays] = self.world.lidar(
                pos, law.heading, law.t, lid.rays, lid.range, lid.fov, lid.include_robots
            )
            col += lid.rays
        if cfg.observation.spectrum:
            out[..., col : col + 2] = state.h
            out[..., col + 2 : col + 4] = _signed_log(state.local_curv)
            mu_min = np.nan_to_num(state.mu[:, 0]) if state.mu.shape[1] else np.zeros(b)
            out[..., col + 4] = _signed_log(mu_min)[:, None]
            col += 5
        assert col == self.obs_dim
        c = cfg.observation.clip
        return np.clip(out, -c, c, out=out).astype(np.float32)

    def global_state(self, state: CoreState, rows: np.ndarray | None = None) -> np.ndarray:
        """Global state (B, state_dim) float32 for centralised critics; with ``rows`` (indices)
        only those rows' (len(rows), state_dim), the same values."""
        law = state.law
        sel = slice(None) if rows is None else rows
        pos, t = law.pos[sel], law.t[sel]
        b = pos.shape[0]
        goal_now = self.scenario.goal_position(state.goal[sel], t)
        targets = goal_now[:, None, :] + self.scenario.slots[None] + state.shift[sel]  # = targets()
        parts = [
            pos.reshape(b, -1),
            law.vel[sel].reshape(b, -1),
            np.cos(law.heading[sel]),
            np.sin(law.heading[sel]),
            (pos - targets).reshape(b, -1),
            goal_now,
            (state.steps[sel] / self.max_cycles)[:, None],
        ]
        c = self.config.observation.clip
        return np.clip(np.concatenate(parts, axis=-1), -c, c).astype(np.float32)
