"""Batched policies over robot sub-envs: ``policy(obs)`` maps (M, obs_dim) to actions (M, action_dim).

Every policy is *shared*: the same function for every robot, fed that robot's observation.
``bind(core)`` tells a policy the scenario's observation layout and action size.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from formation_env.envs.core import FormationCore
from formation_env.errors import ConfigError

__all__ = [
    "EnsemblePolicy",
    "GainSchedulePolicy",
    "HeuristicPolicy",
    "Policy",
    "PurePolicy",
    "RandomPolicy",
    "SB3Policy",
    "make_policy",
    "saved_config",
    "start_from_law",
]


class Policy:
    """Base class: ``bind`` once per scenario, then call on batches of observations."""

    name = "policy"

    def bind(self, core: FormationCore) -> Policy:
        self.action_dim = core.action_dim
        self.layout = dict(_offsets(core.layout))
        self.config = core.config
        return self

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget what earlier calls saw: called when every row starts a new episode (the
        evaluation calls it after each batch of episodes is reset). Stateless policies ignore it."""


def _offsets(layout: list[tuple[str, int]]):
    start = 0
    for name, size in layout:
        yield name, slice(start, start + size)
        start += size


class PurePolicy(Policy):
    """The zero action: λ = I, no shaping (or zero velocity in the ablation mode). The pure law."""

    name = "pure"

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((obs.shape[0], self.action_dim), np.float32)


class RandomPolicy(Policy):
    """Uniform actions in the Box, from its own seeded generator."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, (obs.shape[0], self.action_dim)).astype(np.float32)


class GainSchedulePolicy(Policy):
    """λ gain scheduling plus a one-sided steer when the span direction stalls (``lambda`` mode).

    The first hand-written baseline (called ``heuristic`` before issue 14): a robot far from
    its target whose |h| has dropped well below what the goal alone would give is about to
    stall in a local minimum; it then raises its gain (σ → σ_max) and steers h sideways
    (α → α_max, always to the same side) in proportion to the stall. It acts only once h has
    shrunk, which inside a trap is too late: there λ has nothing left to scale.
    """

    name = "gain_schedule"

    def __init__(self, stall_ratio: float = 0.35, side: float = 1.0) -> None:
        self.stall_ratio = stall_ratio
        self.side = side

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        act = np.zeros((obs.shape[0], self.action_dim), np.float32)
        if self.config.control.mode != "lambda" or "span_direction" not in self.layout:
            return act
        h = obs[:, self.layout["span_direction"]]
        err = obs[:, self.layout["slot_error"]]
        dist = np.linalg.norm(err, axis=-1)
        # the speed the goal alone would ask for: distance / τ, capped at the speed limit
        expect = np.minimum(dist / self.config.law.tau, self.config.law.v_max)
        speed = np.linalg.norm(h, axis=-1)
        stall = np.clip(1.0 - speed / np.maximum(self.stall_ratio * expect, 1e-9), 0.0, 1.0)
        stall = np.where(dist > 2 * self.config.goal.tolerance, stall, 0.0)
        act[:, 0] = stall  # σ from 1 up to σ_max
        act[:, 1] = self.side * stall  # α from 0 up to ±α_max
        return act


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


class HeuristicPolicy(Policy):
    """Escape from potential-field local minima with virtual sub-goals (``lambda`` mode).

    The classic remedy for the local minima of potential fields: keep the law while the way to
    the goal is open; when an obstacle too wide for the field's repulsion to take the team
    round blocks it, go first to a *virtual sub-goal* beside the obstacle's nearer edge, and
    from there on (a new sub-goal if the way is still blocked) — early, while h still carries
    the team: at the balance point inside a trap h vanishes, and with it anything λ can do
    (DESIGN §6).

    Each robot decides from its own observation, for the team: it places itself relative to
    the team's centroid (its ``neighbours`` block) and the goal (``goal_offset``), so that
    teammates seeing the same obstacle pick nearly the same sub-goal and keep their formation.

    1. The way: the corridor from the centroid to the goal, a robot radius + ``margin`` to
       each side, up to the lidar range less the team's extent (so every teammate sees what
       triggers it) or the goal. Its width for the team, below, is that plus the team's extent
       (its farthest robot from the centroid).
    2. Blocked: a lidar hit (in the centroid's frame, widened by half the gap between rays)
       lies in the way (a gap a robot fits through is left to the law). From the blocking ray the hits are followed to both sides while
       neighbouring hits are closer than ``link`` × the ray gap (one obstacle); their ends are
       the obstacle's edges. If the nearer edge (the left one unless the right is nearer by
       ``side_bias`` rad) lies less than ``min_turn`` off the way, the obstacle is narrow and
       the law passes it; otherwise the sub-goal is that edge pushed out sideways by the
       corridor's half-width. It is kept (in the goal's frame) until the centroid comes
       within ``reach`` of it or passes it (it then lies behind, away from the goal), the way
       to the goal opens, or ``patience`` steps pass.
    3. Toward a sub-goal λ turns the robot's h (σ = 1, α clipped to ±α_max) onto the unit
       direction from the centroid to the sub-goal minus ``formation_gain`` × the robot's
       ``formation_error`` and away from teammates nearer than two radii + ``separation``:
       the team heads for the sub-goal together, each robot closing its own formation error,
       which h turned onto a common direction no longer does by itself.
    4. Without lidar, or with no sub-goal: the h-vanishing signal. A robot whose |h| has
       dropped below ``stall_ratio`` of its open-field value (goal stiffness × distance,
       capped at the goal's Huber radius), at a point where its own block of the Hessian is
       positive definite (``local_curvature``: a minimum, not a saddle the law leaves by
       itself), turns left and raises its gain in proportion, as :class:`GainSchedulePolicy`.

    The policy keeps one sub-goal per row of the observation batch; a row whose robot jumped
    (a new episode) forgets its sub-goal. ``lag`` scales how much the trigger distance is
    shortened by the team's extent (1: every teammate sees the trigger; 0: the full range). ``velocity`` mode heads for the same directions at
    the law's speed; ``shaping`` mode keeps the pure law.
    """

    name = "heuristic"

    def __init__(
        self,
        margin: float = 0.4,
        link: float = 1.6,
        min_turn: float = np.pi / 6,
        side_bias: float = np.pi / 6,
        reach: float = 0.4,
        patience: int = 200,
        formation_gain: float = 5.0,
        separation: float = 0.15,
        lag: float = 1.0,
        stall_ratio: float = 0.35,
    ) -> None:
        self.formation_gain = formation_gain
        self.separation = separation
        self.lag = lag
        self.margin = margin
        self.link = link
        self.min_turn = min_turn
        self.side_bias = side_bias
        self.reach = reach
        self.patience = patience
        self.stall_ratio = stall_ratio
        self._goal: np.ndarray | None = None  # (M, 2) sub-goals relative to the goal (NaN: none)

    def bind(self, core: FormationCore) -> Policy:
        super().bind(core)
        lid = core.config.observation.lidar
        self.rays = int(lid.rays)
        self.range = float(lid.range)
        k = max(self.rays, 1)
        self.full_circle = lid.fov >= 2 * np.pi - 1e-12
        if self.full_circle:
            self.ray_offsets = 2 * np.pi * np.arange(k) / k
            self.spacing = 2 * np.pi / k
        elif k == 1:
            self.ray_offsets, self.spacing = np.zeros(1), 0.0
        else:
            self.ray_offsets = -0.5 * lid.fov + lid.fov * np.arange(k) / (k - 1)
            self.spacing = lid.fov / (k - 1)
        self.radius = float(np.max(core.scenario.radius))
        self.jump = 4.0 * core.config.law.v_max * core.config.law.dt  # farther in a step: a reset
        self._goal = None
        return self

    def reset(self) -> None:
        self._goal = None  # (a jump also forgets a row's sub-goal; a new batch may not jump)

    # ------------------------------------------------------------------ geometry
    def _team(self, obs: np.ndarray):
        lay = self.layout
        m = obs.shape[0]
        if "neighbours" in lay:
            nb = obs[:, lay["neighbours"]].astype(np.float64).reshape(m, -1, 2)
            team = np.concatenate([np.zeros((m, 1, 2)), nb], axis=1)
        else:
            team = np.zeros((m, 1, 2))
        centre = team.mean(axis=1)  # the centroid, from the robot
        extent = np.linalg.norm(team - centre[:, None], axis=-1).max(axis=1)
        return centre, extent + self.radius + self.margin, extent

    def _hits(self, obs: np.ndarray):
        """Hit points (M, K, 2) from the robot, their validity (M, K) and ray angles (M, K)."""
        lay = self.layout
        cs = obs[:, lay["heading"]].astype(np.float64)
        ang = np.arctan2(cs[:, 1], cs[:, 0])[:, None] + self.ray_offsets[None]
        reading = obs[:, lay["lidar"]].astype(np.float64)
        r = reading * self.range
        return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1), reading < 1.0, r

    def _blocking(self, rel, r, ok, direction, reach, width):
        """The nearest hit (its ray index, or -1) in the corridor along ``direction``."""
        along = np.einsum("mkd,md->mk", rel, direction)
        lateral = np.abs(rel[..., 0] * direction[:, None, 1] - rel[..., 1] * direction[:, None, 0])
        pad = 0.5 * r * np.tan(0.5 * min(self.spacing, np.pi / 2))
        inside = ok & (along > 0.0) & (along < reach[:, None]) & (lateral < width[:, None] + pad)
        s = np.where(inside, along, np.inf)
        k = np.argmin(s, axis=1)
        return np.where(np.isfinite(s.min(axis=1)), k, -1)

    def _edge(self, hits, ok, r, k0, side):
        """Index (M,) of the last hit linked to ray ``k0`` going round to ``side`` (+1: left)."""
        m, k = ok.shape
        cur = k0.copy()
        alive = k0 >= 0
        ar = np.arange(m)
        for _ in range(k // 2):
            nxt = cur + int(side)
            if self.full_circle:
                nxt %= k
            inside = (nxt >= 0) & (nxt < k)
            nxt_c = np.clip(nxt, 0, k - 1)
            gap = np.linalg.norm(hits[ar, nxt_c] - hits[ar, cur], axis=-1)
            limit = self.link * np.maximum(r[ar, cur], r[ar, nxt_c]) * self.spacing + 0.2
            go = alive & inside & ok[ar, nxt_c] & (gap < limit)
            cur = np.where(go, nxt_c, cur)
            alive = go
        return cur

    def subgoals(self, obs: np.ndarray) -> np.ndarray:
        """(M, 2) each robot's current virtual sub-goal relative to the goal (NaN where the way
        is open or the obstacle narrow), updating the policy's memory."""
        lay, cfg = self.layout, self.config
        m = obs.shape[0]
        offset = obs[:, lay["goal_offset"]].astype(np.float64)  # the robot, from the goal
        if self._goal is None or self._goal.shape[0] != m:
            self._goal = np.full((m, 2), np.nan)
            self._age = np.zeros(m, dtype=np.int64)
            self._last = offset.copy()
        reset = np.linalg.norm(offset - self._last, axis=-1) > self.jump
        self._goal[reset] = np.nan
        self._last = offset.copy()
        if self.rays == 0 or "lidar" not in lay:
            return self._goal.copy()
        centre, width, extent = self._team(obs)
        way = -offset - centre
        dist = np.linalg.norm(way, axis=-1)
        g = way / np.maximum(dist, 1e-9)[:, None]
        hits, ok, r = self._hits(obs)
        rel = hits - centre[:, None, :]
        trigger = np.maximum(self.range - self.lag * (extent + self.margin), 0.5 * self.range)
        # the way is blocked where a robot could not pass straight (gaps the team can squeeze
        # through, the law takes it through); sub-goals then keep the whole team clear
        narrow = np.full(m, self.radius + self.margin)
        k0 = self._blocking(rel, r, ok, g, np.minimum(trigger, dist), narrow)
        open_way = (k0 < 0) | (dist <= 2 * cfg.goal.tolerance)
        active = ~np.isnan(self._goal[:, 0])
        self._age = np.where(active, self._age + 1, 0)
        here = offset + centre  # the centroid, from the goal
        to_sub = self._goal - here
        done = active & (
            open_way
            | (np.linalg.norm(to_sub, axis=-1) < self.reach)
            | (np.einsum("md,md->m", np.nan_to_num(to_sub), g) < 0.0)  # passed: it lies behind
            | (self._age > self.patience)
        )
        self._goal[done] = np.nan
        new = np.isnan(self._goal[:, 0]) & ~open_way
        if new.any():
            idx = np.flatnonzero(new)
            base = np.arctan2(g[idx, 1], g[idx, 0])
            ends, angles = {}, {}
            k = ok.shape[1]
            cs = obs[idx, lay["heading"]].astype(np.float64)
            heading = np.arctan2(cs[:, 1], cs[:, 0])
            for side in (1.0, -1.0):
                e = self._edge(hits[idx], ok[idx], r[idx], k0[idx], side)
                # the true edge lies somewhere before the next ray: take that ray's direction
                # at the edge's range (or the edge itself where the scan ended on the fov)
                nxt = (e + int(side)) % k if self.full_circle else np.clip(e + int(side), 0, k - 1)
                ray = heading + self.ray_offsets[nxt]
                unit = np.stack([np.cos(ray), np.sin(ray)], -1)
                p = unit * r[idx, e][:, None] - centre[idx]  # the edge, from the centroid
                ends[side] = p
                angles[side] = side * np.arctan2(
                    np.sin(np.arctan2(p[:, 1], p[:, 0]) - base),
                    np.cos(np.arctan2(p[:, 1], p[:, 0]) - base),
                )
            cand, turn, valid = {}, {}, {}
            for side in (1.0, -1.0):
                edge = ends[side]
                dist_e = np.maximum(np.linalg.norm(edge, axis=-1), 1e-9)
                turn[side] = angles[side] + np.arcsin(np.clip(width[idx] / dist_e, 0.0, 1.0))
                u = edge / dist_e[:, None]
                out = side * np.stack([-u[:, 1], u[:, 0]], -1)  # sideways, away from the obstacle
                cand[side] = edge + width[idx, None] * out  # from the centroid
                # the sub-goal must be reachable: the corridor to it free of lidar hits
                span = np.linalg.norm(cand[side], axis=-1)
                dirn = cand[side] / np.maximum(span, 1e-9)[:, None]
                valid[side] = self._blocking(rel[idx], r[idx], ok[idx], dirn, span, width[idx]) < 0
            prefer = np.where(turn[-1.0] + self.side_bias < turn[1.0], -1.0, 1.0)
            side = np.where(
                np.where(prefer > 0, valid[1.0], valid[-1.0]), prefer, -prefer
            )
            pick_valid = np.where(side > 0, valid[1.0], valid[-1.0])
            pick_turn = np.where(side > 0, turn[1.0], turn[-1.0])
            sub = here[idx] + np.where(side[:, None] > 0, cand[1.0], cand[-1.0])
            # a narrow obstacle (a small turn clears it) the law's repulsion passes by itself
            wide = pick_valid & (pick_turn >= self.min_turn)
            self._goal[idx[wide]] = sub[wide]
            self._age[idx[wide]] = 0
        return self._goal.copy()

    # ------------------------------------------------------------------ actions
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        m = obs.shape[0]
        act = np.zeros((m, self.action_dim), np.float32)
        mode = self.config.control.mode
        lay, cfg = self.layout, self.config
        if mode == "shaping" or "span_direction" not in lay:
            return act
        h = obs[:, lay["span_direction"]].astype(np.float64)
        speed = np.linalg.norm(h, axis=-1)
        dist = np.linalg.norm(obs[:, lay["slot_error"]].astype(np.float64), axis=-1)
        sub = self.subgoals(obs)
        steer = ~np.isnan(sub[:, 0])
        centre = self._team(obs)[0]
        here = obs[:, lay["goal_offset"]].astype(np.float64) + centre  # the centroid, from the goal
        # toward the sub-goal as a team, each robot also closing its own formation error (h
        # turned onto a common direction no longer holds the formation by itself)
        way = sub - here
        way = way / np.maximum(np.linalg.norm(way, axis=-1), 1e-9)[:, None]
        if "formation_error" in lay:
            way = way - self.formation_gain * obs[:, lay["formation_error"]].astype(np.float64)
        if "neighbours" in lay:  # and keeping clear of teammates closer than ``separation``
            nb = obs[:, lay["neighbours"]].astype(np.float64).reshape(m, -1, 2)
            gap = np.linalg.norm(nb, axis=-1)
            near = np.clip((2 * self.radius + self.separation - gap) / self.separation, 0.0, None)
            way = way - 2.0 * np.einsum("mk,mkd->md", near, nb / np.maximum(gap, 1e-9)[..., None])
        d = np.where(steer[:, None], way, h)
        alpha = _wrap(np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(h[:, 1], h[:, 0]))
        # the h-vanishing signal: |h| far below its open-field value, at a minimum
        huber = cfg.goal.huber_radius if cfg.goal.huber_radius is not None else np.inf
        expect = cfg.goal.stiffness * np.minimum(dist, huber)
        stall = np.clip(1.0 - speed / np.maximum(self.stall_ratio * expect, 1e-9), 0.0, 1.0)
        stall = np.where(dist > 2 * cfg.goal.tolerance, stall, 0.0)
        if "local_curvature" in lay:
            stall = np.where(obs[:, lay["local_curvature"]].min(axis=-1) > 0.0, stall, 0.0)
        stall = np.where(steer, 0.0, stall)
        amax = cfg.control.alpha_max
        if mode == "velocity":
            a = np.arctan2(h[:, 1], h[:, 0]) + np.where(steer, np.clip(alpha, -amax, amax), stall * amax)
            act[:] = np.stack([np.cos(a), np.sin(a)], -1) * (speed > 1e-9)[:, None]
            return act
        act[:, 0] = stall  # σ from 1 up to σ_max (the stall rule only)
        act[:, 1] = np.where(steer, np.clip(alpha / amax, -1.0, 1.0), stall)
        return act


class SB3Policy(Policy):
    """A saved stable-baselines3 model (zip) used deterministically as a shared policy."""

    def __init__(self, path: str | Path, *, deterministic: bool = True) -> None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"policy: no model file at {p}")
        try:
            from stable_baselines3 import PPO
        except ImportError as exc:  # pragma: no cover
            raise ConfigError(
                "policy: loading a model needs stable-baselines3: pip install 'formation_env[train]'"
            ) from exc
        self.model = PPO.load(str(p), device="cpu")
        #: the resolved scenario config saved beside the model (``<stem>.config.yaml`` or a run's
        #: ``config.yaml``), if there is one
        self.config_path = saved_config(p)
        self.deterministic = deterministic
        self.name = p.stem
        self._prepare: Any = None  # set by bind for centralised-critic models
        self._history: Any = None  # set by bind for models trained on observation histories

    def bind(self, core: FormationCore) -> Policy:
        super().bind(core)
        want = self.model.observation_space.shape
        # a centralised-critic model (formation_env.agents.critic) acts on the first
        # ``local_obs_dim`` entries of its input: the rest is the critic's, padded with zeros the
        # actor never reads, or (``actor_team``) rebuilt from the batch of whole teams
        pol = self.model.policy
        local = getattr(pol, "local_obs_dim", None)
        self._prepare = None
        self._history = None
        hist = getattr(self.model, "frame_history", None)
        if hist is not None:  # trained on stacked observations (formation_env.agents.history)
            from formation_env.agents.history import History

            self._history = History(hist["frames"], hist["stride"])
            if want[0] % self._history.frames == 0:
                want = (want[0] // self._history.frames,)
        if local is not None:
            full = int(want[0])
            want = (local,)
            if getattr(pol, "actor_team", False):
                from formation_env.agents.critic import actor_input

                self._prepare = lambda o: actor_input(o, local, pol.num_robots, full)
            else:
                self._prepare = lambda o: np.concatenate([o, np.zeros((o.shape[0], full - local), o.dtype)], axis=1)
        if want != (core.obs_dim,) or self.model.action_space.shape != (core.action_dim,):
            raise ConfigError(
                f"policy: model {self.name} expects observations {want} and actions {self.model.action_space.shape}, "
                f"scenario {core.config.name!r} has ({core.obs_dim},) and ({core.action_dim},) "
                f"(control mode {core.config.control.mode!r}); evaluate it on the config it was trained on"
                + (f": {self.config_path}" if self.config_path else "")
            )
        return self

    def model_input(self, obs: np.ndarray) -> np.ndarray:
        """The model's input for this step's observations (M, obs_dim): the observation history
        pushed and stacked, the critic's part padded or the team's rebuilt. Call once per step."""
        if self._history is not None:
            self._history.push(obs)
            obs = self._history.stacked()
        if self._prepare is not None:
            obs = self._prepare(obs)
        return obs

    def act(self, inp: np.ndarray) -> np.ndarray:
        """Actions (M, action_dim) float32 for a :meth:`model_input`."""
        act, _ = self.model.predict(inp, deterministic=self.deterministic)
        return np.asarray(act, np.float32)

    def values(self, inp: np.ndarray) -> np.ndarray:
        """The critic's value (M,) of a :meth:`model_input`: the return it expects from here."""
        import torch

        with torch.no_grad():
            v = self.model.policy.predict_values(torch.as_tensor(np.asarray(inp, np.float32)))
        return v.numpy().reshape(-1).astype(np.float64)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(self.model_input(obs))

    def reset(self) -> None:
        if self._history is not None:
            self._history.clear()


class EnsemblePolicy(Policy):
    """Several SB3 models of one scenario and control mode, one acting at a time per team: the
    one whose critic expects the most of the team's situation (the mean of its value over the
    team's robots), each step (``commit="step"``) or chosen at the episode's first step and kept
    (``commit="episode"``).

    The acting model is the best of the members by their own value estimates — generalised
    policy improvement (Barreto et al., 2017) with state values. Models trained alike fail on
    different layouts, so a team that picks by what each model expects of the layout in front of
    it can do better than any one. Nothing looks ahead: each choice uses only the team's current
    observations (and each model's own history, if it stacks observations), as the members do.

    The observation batch must hold whole teams in robot order (rows b·N … b·N + N − 1), as the
    batched evaluation and the PettingZoo env give them.
    """

    name = "ensemble"

    def __init__(self, paths: list[str | Path], *, commit: str = "step") -> None:
        if len(paths) < 2:
            raise ConfigError(f"policy: an ensemble needs at least two models, got {len(paths)}")
        if commit not in ("step", "episode"):
            raise ConfigError(f"policy: ensemble commit must be 'step' or 'episode', got {commit!r}")
        self.members = [SB3Policy(p) for p in paths]
        self.commit = commit
        self.config_path = self.members[0].config_path
        self.name = "ensemble(" + ", ".join(m.name for m in self.members) + ")"
        self._choice: np.ndarray | None = None

    def bind(self, core: FormationCore) -> Policy:
        super().bind(core)
        for m in self.members:
            m.bind(core)
        self.num_robots = core.num_robots
        self._choice = None
        return self

    def reset(self) -> None:
        for m in self.members:
            m.reset()
        self._choice = None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        n = self.num_robots
        if obs.shape[0] % n:
            raise ConfigError(
                f"policy: {self.name} needs whole teams of {n} robots per batch, got {obs.shape[0]} rows"
            )
        inputs = [m.model_input(obs) for m in self.members]  # every member's history moves on
        if self._choice is None or self.commit == "step" or self._choice.shape[0] != obs.shape[0] // n:
            v = np.stack([m.values(x) for m, x in zip(self.members, inputs)])  # (K, M)
            self._choice = np.argmax(v.reshape(len(self.members), -1, n).mean(axis=2), axis=0)
        rows = np.repeat(self._choice, n)
        # every member acts on the whole batch, as alone: a sub-batch would round differently in
        # float32 (measured 6e-8), and results would then depend on which teams chose whom
        acts = np.stack([m.act(x) for m, x in zip(self.members, inputs)])  # (K, M, A)
        return acts[rows, np.arange(obs.shape[0])]


def start_from_law(policy: object) -> None:
    """Zero the action head (last layer's weights and bias) of an SB3 actor-critic ``policy``.

    Its mean action is then exactly 0 for every observation — the pure law in the ``lambda``
    and ``shaping`` modes — and stays so under tanh squashing (gSDE); the exploration spread is
    the policy's own (``log_std_init``). The gradient of the zeroed layer is not zero, so the
    first update moves it off the law where the advantage says so.
    """
    import torch

    head = getattr(policy, "action_net", None)
    if not isinstance(head, torch.nn.Linear):
        raise ConfigError(f"start_from_law: expected an SB3 policy with a linear action_net, got {head!r}")
    with torch.no_grad():
        head.weight.zero_()
        head.bias.zero_()


def saved_config(model: str | Path) -> Path | None:
    """The config a model was trained on: ``<stem>.config.yaml`` beside it, or its run's
    ``config.yaml``; for an ensemble manifest, its first member's."""
    p = Path(model)
    if p.name.endswith(ENSEMBLE_SUFFIX) and p.is_file():
        return saved_config(ensemble_members(p)[0][0])
    for cand in (p.with_name(f"{p.stem}.config.yaml"), p.parent / "config.yaml"):
        if cand.is_file():
            return cand
    return None


#: an ensemble manifest: ``members`` (model paths relative to the manifest) and ``commit``
ENSEMBLE_SUFFIX = ".ensemble.yaml"


def ensemble_members(manifest: str | Path) -> tuple[list[Path], str]:
    """The member paths and the ``commit`` rule of an ensemble manifest (a YAML mapping
    ``{members: [a.zip, ...], commit: step | episode}``), with a :class:`ConfigError` naming the
    file and the field when it is malformed."""
    import yaml

    p = Path(manifest)
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"policy: cannot read the ensemble manifest {p}: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("members"), list):
        raise ConfigError(f"{p}: members: expected a list of model paths")
    unknown = set(data) - {"members", "commit", "description"}
    if unknown:
        raise ConfigError(f"{p}: unknown field(s) {sorted(unknown)}; expected members, commit, description")
    members = []
    for k, m in enumerate(data["members"]):
        if not isinstance(m, str):
            raise ConfigError(f"{p}: members[{k}]: expected a path, got {m!r}")
        members.append(p.parent / m)
    return members, data.get("commit", "step")


def make_policy(spec: str | Policy, *, seed: int = 0) -> Policy:
    """``"pure"``, ``"random"``, ``"heuristic"`` (:class:`HeuristicPolicy`), ``"gain_schedule"``
    (the earlier heuristic), a path to an SB3 zip or an RLlib checkpoint directory
    (:class:`~formation_env.agents.rllib.RLlibPolicy`), ``"ensemble:[step:|episode:]A.zip,B.zip,…"`` or
    an ensemble manifest ``NAME.ensemble.yaml`` (:class:`EnsemblePolicy`), or a Policy instance."""
    if isinstance(spec, Policy):
        return spec
    if spec == "pure":
        return PurePolicy()
    if spec == "random":
        return RandomPolicy(seed)
    if spec == "heuristic":
        return HeuristicPolicy()
    if spec == "gain_schedule":
        return GainSchedulePolicy()
    if isinstance(spec, str) and spec.startswith("ensemble:"):
        body = spec[len("ensemble:") :]
        commit = "step"
        if body.startswith("episode:") or body.startswith("step:"):
            commit, body = body.split(":", 1)
        return EnsemblePolicy([p for p in body.split(",") if p], commit=commit)
    if isinstance(spec, str | Path) and str(spec).endswith(ENSEMBLE_SUFFIX):
        members, commit = ensemble_members(spec)
        pol = EnsemblePolicy(members, commit=commit)
        pol.name = Path(spec).name[: -len(ENSEMBLE_SUFFIX)]
        return pol
    if isinstance(spec, str | Path) and (str(spec).endswith(".zip") or Path(spec).is_file()):
        return SB3Policy(spec)
    if isinstance(spec, str | Path) and Path(spec).is_dir():
        from formation_env.agents.rllib import RLlibPolicy, is_rllib_checkpoint

        if is_rllib_checkpoint(spec):
            return RLlibPolicy(spec)
    raise ConfigError(
        "policy: expected 'pure', 'random', 'heuristic' or a path to a model .zip (SB3) or an "
        f"RLlib checkpoint directory (or 'gain_schedule', the earlier heuristic), got {spec!r}"
    )
