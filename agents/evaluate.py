"""Seeded evaluation of a policy on a scenario, with confidence intervals.

Episode k of an evaluation with seed S is the episode that ``parallel_env(scenario).reset(seed=S + k)``
starts, run to its end. Episodes run in waves of ``batch`` rows of the batched VecEnv (row b of a
wave seeded S + wave·batch + b), so the numbers do not depend on the batch size.
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from formation_env.agents.policies import Policy, make_policy

from formation_env.config import load_config
from formation_env.errors import ConfigError, SeedError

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
    progress: bool = False,
) -> list[EpisodeResult]:
    """Run ``episodes`` seeded episodes of ``policy``; returns one :class:`EpisodeResult` each.

    ``progress``: a bar on stderr (tqdm; a line per finished wave without it) over the steps
    of all episodes, each counted as ``episode.max_cycles`` steps (an early end adds the rest
    at once), with the finished episodes beside it.
    """
    from formation_env.envs._seeding import check_seed

    if isinstance(episodes, bool) or not isinstance(episodes, int | np.integer) or episodes < 1:
        raise ConfigError(f"episodes: expected a positive integer, got {episodes!r}")
    if check_seed(seed) is None:
        raise SeedError("seed: expected a non-negative integer (episode k uses seed + k), got None")
    seed = int(seed)
    cfg = load_config(scenario, overrides)
    results: list[EpisodeResult] = []
    bar = _ProgressBar(episodes, cfg.episode.max_cycles) if progress else None
    try:
        return _evaluate(cfg, policy, episodes, seed, batch, bar, results)
    finally:
        if bar is not None:
            bar.close()


class _ProgressBar:
    """Steps of ``episodes`` episodes of ``max_cycles`` steps each on stderr, finished episodes
    beside them: tqdm's bar, else a line per finished wave. Counting steps, not episodes, keeps
    the bar moving while a wave's episodes run (they tend to end together)."""

    def __init__(self, episodes: int, max_cycles: int) -> None:
        self.episodes, self.done = episodes, 0
        try:
            from tqdm.auto import tqdm

            self._bar: Any = tqdm(
                total=episodes * max_cycles,
                unit="step",
                unit_scale=True,
                desc="evaluating",
                file=sys.stderr,
                postfix=f"episodes 0/{episodes}",
            )
        except ImportError:  # tqdm comes with the train extra; without it, plain lines
            self._bar = None

    def advance(self, steps: int) -> None:
        if self._bar is not None and steps:
            self._bar.update(steps)

    def finished(self, k: int, *, wave_done: bool) -> None:
        self.done += k
        if self._bar is not None:
            self._bar.set_postfix_str(f"episodes {self.done}/{self.episodes}", refresh=False)
        elif wave_done:
            print(f"evaluating: {self.done}/{self.episodes} episodes", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _evaluate(cfg, policy, episodes, seed, batch, bar, results) -> list[EpisodeResult]:
    """The waves of :func:`evaluate`, appended to ``results``."""
    from formation_env.envs.vec import FormationVecEnv

    pol = None
    for start in range(0, episodes, batch):
        rows = min(batch, episodes - start)
        venv = FormationVecEnv(cfg, rows, seed=seed + start)
        if pol is None:
            pol = make_policy(policy, seed=seed).bind(venv.core)
        n = venv.num_robots
        dt = cfg.law.dt
        obs = venv.reset()
        if hasattr(pol, "reset"):  # every row starts an episode: a policy with memory forgets
            pol.reset()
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
        reported = 0
        while live.any():
            if bar is not None:
                bar.advance(int(live.sum()))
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
                    if bar is not None:  # the steps this episode did not need
                        bar.advance(cfg.episode.max_cycles - final[b][1])
            if bar is not None and len(final) > reported:
                bar.finished(len(final) - reported, wave_done=not live.any())
                reported = len(final)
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
