"""Seeded evaluation of a policy on a scenario, with confidence intervals.

Episode k of an evaluation with seed S is the episode that ``parallel_env(scenario).reset(seed=S + k)``
starts, run to its end. Episodes run in waves of ``batch`` rows of the batched VecEnv (row b of a
wave seeded S + wave·batch + b), so the numbers do not depend on the batch size.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from formation_env.agents.policies import Policy, make_policy

from formation_env.config import load_config
from formation_env.errors import ConfigError

__all__ = ["EpisodeResult", "Summary", "evaluate", "summarize", "summary_table"]


@dataclass(frozen=True)
class EpisodeResult:
    seed: int
    success: bool
    collided: bool
    steps: int
    time_to_goal: float  # seconds, NaN without success
    episode_return: float  # team return (mean over robots of the summed rewards)
    mean_formation_error: float
    max_formation_error: float
    max_holonomic_residual: float
    max_velocity_residual: float
    min_clearance: float


@dataclass(frozen=True)
class Summary:
    scenario: str
    policy: str
    episodes: int
    success_rate: tuple[float, float, float]  # value, 95% CI low, high (Wilson)
    collision_rate: tuple[float, float, float]
    mean_formation_error: tuple[float, float, float]  # mean, 95% CI (normal approximation)
    max_formation_error: float
    max_holonomic_residual: float
    max_velocity_residual: float
    time_to_goal: tuple[float, float, float]  # over successful episodes
    episode_return: tuple[float, float, float]


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float, float]:
    if n == 0:
        return (math.nan, math.nan, math.nan)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (p, max(0.0, centre - half), min(1.0, centre + half))


def _mean_ci(x: Sequence[float], z: float = 1.96) -> tuple[float, float, float]:
    a = np.asarray([v for v in x if np.isfinite(v)], dtype=np.float64)
    if a.size == 0:
        return (math.nan, math.nan, math.nan)
    m = float(a.mean())
    half = z * float(a.std(ddof=1)) / math.sqrt(a.size) if a.size > 1 else 0.0
    return (m, m - half, m + half)


def evaluate(
    scenario: str | Path | Mapping[str, Any],
    policy: str | Policy,
    *,
    episodes: int = 100,
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    batch: int = 16,
) -> list[EpisodeResult]:
    """Run ``episodes`` seeded episodes of ``policy``; returns one :class:`EpisodeResult` each."""
    from formation_env.envs.vec import FormationVecEnv

    if episodes < 1:
        raise ConfigError(f"episodes: expected a positive integer, got {episodes}")
    cfg = load_config(scenario, overrides)
    results: list[EpisodeResult] = []
    pol = None
    for start in range(0, episodes, batch):
        rows = min(batch, episodes - start)
        venv = FormationVecEnv(cfg, rows, seed=seed + start)
        if pol is None:
            pol = make_policy(policy, seed=seed).bind(venv.core)
        n = venv.num_robots
        dt = cfg.law.dt
        obs = venv.reset()
        live = np.ones(rows, bool)
        agg = {
            "collided": np.zeros(rows, bool),
            "ferr_sum": np.zeros(rows),
            "ferr_max": np.zeros(rows),
            "hol": np.zeros(rows),
            "vel": np.zeros(rows),
            "clear": np.full(rows, np.inf),
        }
        final: dict[int, tuple[bool, int, float]] = {}
        while live.any():
            obs, _, dones, infos = venv.step(pol(obs))
            out = venv.last_output
            for b in np.flatnonzero(live):
                agg["collided"][b] |= bool(np.any(out.collisions[b] > 0))
                agg["ferr_sum"][b] += float(out.formation_error[b].mean())
                agg["ferr_max"][b] = max(agg["ferr_max"][b], float(out.formation_error[b].max()))
                agg["hol"][b] = max(agg["hol"][b], float(out.holonomic_residual[b]))
                agg["vel"][b] = max(agg["vel"][b], float(out.velocity_residual[b]))
                agg["clear"][b] = min(agg["clear"][b], float(out.clearance[b].min()))
                if dones[b * n]:
                    inf = infos[b * n]
                    final[b] = (
                        bool(inf["success"]),
                        int(inf["episode_length"]),
                        float(inf["episode_return"]),
                    )
                    live[b] = False
        for b in range(rows):
            ok, steps, ret = final[b]
            results.append(
                EpisodeResult(
                    seed=seed + start + b,
                    success=ok,
                    collided=bool(agg["collided"][b]),
                    steps=steps,
                    time_to_goal=steps * dt if ok else math.nan,
                    episode_return=ret,
                    mean_formation_error=float(agg["ferr_sum"][b] / steps),
                    max_formation_error=float(agg["ferr_max"][b]),
                    max_holonomic_residual=float(agg["hol"][b]),
                    max_velocity_residual=float(agg["vel"][b]),
                    min_clearance=float(agg["clear"][b]),
                )
            )
    return results


def summarize(results: Sequence[EpisodeResult], scenario: str, policy: str) -> Summary:
    n = len(results)
    return Summary(
        scenario=scenario,
        policy=policy,
        episodes=n,
        success_rate=_wilson(sum(r.success for r in results), n),
        collision_rate=_wilson(sum(r.collided for r in results), n),
        mean_formation_error=_mean_ci([r.mean_formation_error for r in results]),
        max_formation_error=max(r.max_formation_error for r in results),
        max_holonomic_residual=max(r.max_holonomic_residual for r in results),
        max_velocity_residual=max(r.max_velocity_residual for r in results),
        time_to_goal=_mean_ci([r.time_to_goal for r in results]),
        episode_return=_mean_ci([r.episode_return for r in results]),
    )


def _ci(v: tuple[float, float, float], fmt: str) -> str:
    if not np.isfinite(v[0]):
        return "–"
    return f"{v[0]:{fmt}} [{v[1]:{fmt}}, {v[2]:{fmt}}]"


def summary_table(summaries: Sequence[Summary]) -> str:
    """A Markdown table, one row per summary (95% confidence intervals in brackets)."""
    head = (
        "| scenario | policy | episodes | success | collision | mean formation error | max formation error "
        "| max holonomic residual | max velocity residual | time to goal [s] | return |"
    )
    lines = [head, "|" + "---|" * 11]
    for s in summaries:
        lines.append(
            f"| {s.scenario} | {s.policy} | {s.episodes} | {_ci(s.success_rate, '.2f')} | {_ci(s.collision_rate, '.2f')} "
            f"| {_ci(s.mean_formation_error, '.3f')} | {s.max_formation_error:.3f} | {s.max_holonomic_residual:.1e} "
            f"| {s.max_velocity_residual:.1e} | {_ci(s.time_to_goal, '.1f')} | {_ci(s.episode_return, '.2f')} |"
        )
    return "\n".join(lines)


def write_csv(results: Sequence[EpisodeResult], path: str | Path) -> None:
    rows = [asdict(r) for r in results]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
