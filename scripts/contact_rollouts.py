"""Long random rollouts that check the contact invariants of DESIGN §4 step 9 (robots are solid).

    python scripts/contact_rollouts.py [--steps 100000] [--batch 256] [--swarm-batch 32]
        [--scenarios corridor swarm ...] [--modes]

For every shipped scenario (and ``swarm`` at ``robots.count: 100``) it steps B envs of the
batched core with uniform random actions in [-1, 1] until B × steps ≥ ``--steps`` env-steps,
resetting finished rows, and checks after *every* step of every row:

* every pair of robots: centre distance − (r_i + r_j) ≥ −skin (no overlap, no tunnelling);
* every robot: clearance to every obstacle ≥ −skin (crushed robots included: they are moved
  out, never left inside).

It prints a Markdown table: env-steps, the smallest pair gap and clearance seen, robot–robot
contacts (pairs that met), obstacle hits (robots) and crushes per 1,000 env-steps, the largest
holonomic residual of rows with no crush, rows that broke an invariant, and the wall time. ``--modes`` adds a second table: ``world.robot_contact`` off / stop / slide where robots
meet — the pure law on an antipodal swap of 8 robots (without and with robot repulsion) and
on swarm without repulsion, and random actions on swarm: success rate, mean steps to success,
robot contacts per episode and the smallest pair gap, so the default can be judged.
Exit status 1 if an invariant broke.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import formation_env
from formation_env.envs.core import FormationCore


def _gaps(pos: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(B,) smallest centre distance − (r_i + r_j) of each row."""
    n = pos.shape[1]
    if n < 2:
        return np.full(pos.shape[0], np.inf)
    gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) - (radius[:, None] + radius)
    gap[:, np.arange(n), np.arange(n)] = np.inf
    return gap.min(axis=(1, 2))


def rollout(name: str, overrides: dict | None, total: int, batch: int, seed: int = 0) -> dict:
    cfg = formation_env.load_config(name, overrides)
    core = FormationCore(cfg, batch)
    rngs = [np.random.default_rng(seed + b) for b in range(batch)]
    act_rng = np.random.default_rng(seed + 10_000)
    state = core.initial_state(rngs)
    radius = core.scenario.radius
    skin = core.world.skin
    steps = -(-total // batch)
    worst_gap, worst_clear, worst_res = np.inf, np.inf, 0.0
    contacts = hits = crushes = 0
    broken = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        acts = act_rng.uniform(-1.0, 1.0, (batch, core.num_robots, core.action_dim))
        state, out = core.step(state, acts)
        pos = state.law.pos
        gap = _gaps(pos, radius)
        clear = out.clearance.min(axis=1)
        worst_gap = min(worst_gap, float(gap.min()))
        worst_clear = min(worst_clear, float(clear.min()))
        broken += int(np.sum((gap < -skin) | (clear < -skin)))
        crushed = out.crushed.any(axis=1)
        if np.any(~crushed):
            worst_res = max(worst_res, float(out.holonomic_residual[~crushed].max()))
        crushes += int(out.crushed.sum())
        contacts += int(out.contacts.sum()) // 2  # each pair counts for both robots
        hits += int((out.collisions - out.contacts - out.crushed).sum())
        done = out.terminated | out.truncated
        if np.any(done):
            state = core.reset(state, done, rngs)
    wall = time.perf_counter() - t0
    n_env = steps * batch
    return {
        "scenario": name + ("" if not overrides else f" ({overrides['robots.count']} robots)"),
        "env-steps": n_env,
        "min gap - (ri+rj)": worst_gap,
        "min clearance": worst_clear,
        "robot contacts / 1k": 1000 * contacts / n_env,
        "obstacle hits / 1k": 1000 * hits / n_env,
        "crushes / 1k": 1000 * crushes / n_env,
        "max residual (no crush)": worst_res,
        "broken": broken,
        "wall [s]": wall,
    }


def swap_config(n: int = 8, repulsion: bool = False) -> dict:
    """``n`` free robots on a ring, each with its slot on the opposite side: the pure law drives
    them all through the centre at once (the classic antipodal swap)."""
    ang = 2 * np.pi * np.arange(n) / n
    ring = 1.5 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return {
        "name": "antipodal_swap",
        "robots": {"count": n, "radius": 0.15, "spawn": {"positions": ring.tolist(), "jitter": 0.1}},
        "formation": {"shape": "offsets", "offsets": (-ring).tolist(), "kind": "none"},
        "goal": {"type": "point", "point": [0.0, 0.0], "tolerance": 0.3},
        "fields": {
            "robot_repulsion": {"eta": 0.05, "d0": 0.3} if repulsion else None,
            "obstacle": None,
        },
        "law": {"dt": 0.05, "v_max": 1.0},
        "episode": {"max_cycles": 400, "formation_tolerance": 0.3},
    }


def compare_modes(episodes: int, seed: int = 0) -> list[list[str]]:
    """The pure law (zero actions) with robot_contact off / stop / slide where robots meet:
    the antipodal swap (without and with robot repulsion) and swarm without repulsion; and
    random actions on swarm. Success rate, mean steps to success, contacts per episode."""
    cases = [
        ("swap, no repulsion", swap_config(), {}, False),
        ("swap, repulsion", swap_config(repulsion=True), {}, False),
        ("swarm, no repulsion", "swarm", {"fields.robot_repulsion": None}, False),
        ("swarm, random actions", "swarm", {}, True),
    ]
    rows = []
    for label, scenario, ov, random_actions in cases:
        for mode in ("off", "stop", "slide"):
            cfg = formation_env.load_config(
                scenario, {**ov, "world.robot_contact": mode, "episode.terminate_on_success": True}
            )
            core = FormationCore(cfg, episodes)
            rngs = [np.random.default_rng(seed + b) for b in range(episodes)]
            act_rng = np.random.default_rng(seed + 99)
            state = core.initial_state(rngs)
            shape = (episodes, core.num_robots, core.action_dim)
            live = np.ones(episodes, dtype=bool)
            success = np.zeros(episodes, dtype=bool)
            length = np.zeros(episodes)
            events = np.zeros(episodes)
            overlap = np.inf
            while np.any(live):
                acts = act_rng.uniform(-1, 1, shape) if random_actions else np.zeros(shape)
                state, out = core.step(state, acts)
                events += np.where(live, out.contacts.sum(axis=1) / 2, 0)
                length += live
                success |= live & state.success
                overlap = min(overlap, float(_gaps(state.law.pos, core.scenario.radius).min()))
                live &= ~(out.terminated | out.truncated)
            mean_len = float(length[success].mean()) if np.any(success) else float("nan")
            rows.append(
                [
                    label,
                    mode,
                    f"{success.mean():.2f}",
                    f"{mean_len:.0f}",
                    f"{events.mean():.1f}",
                    f"{overlap:.3g}",
                ]
            )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000, help="env-steps per scenario")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--swarm-batch", type=int, default=32, help="B for swarm at 100 robots")
    ap.add_argument("--scenarios", nargs="*", default=None)
    ap.add_argument("--modes", action="store_true", help="also compare off / stop / slide")
    ap.add_argument("--episodes", type=int, default=32)
    args = ap.parse_args()
    sys.path.insert(0, "benchmarks")
    from _util import print_table

    names = args.scenarios or formation_env.list_scenarios()
    runs = [(n, None, args.batch) for n in names]
    if args.scenarios is None or "swarm100" in args.scenarios:
        runs = [r for r in runs if r[0] != "swarm100"]
        runs.append(("swarm", {"robots.count": 100}, args.swarm_batch))
    results = []
    for name, ov, b in runs:
        r = rollout(name, ov, args.steps, b)
        results.append(r)
        print(f"  {r['scenario']}: {r['env-steps']} env-steps in {r['wall [s]']:.0f} s", flush=True)
    heads = list(results[0])
    print()
    print_table(
        heads,
        [
            [
                r["scenario"],
                f"{r['env-steps']:,}",
                f"{r['min gap - (ri+rj)']:.3g}",
                f"{r['min clearance']:.3g}",
                f"{r['robot contacts / 1k']:.1f}",
                f"{r['obstacle hits / 1k']:.1f}",
                f"{r['crushes / 1k']:.2f}",
                f"{r['max residual (no crush)']:.2g}",
                str(r["broken"]),
                f"{r['wall [s]']:.0f}",
            ]
            for r in results
        ],
    )
    if args.modes:
        print()
        print_table(
            [
                "case",
                "robot_contact",
                "success rate",
                "mean steps to success",
                "robot contacts / episode",
                "min gap - (ri+rj)",
            ],
            compare_modes(args.episodes),
        )
    return 1 if any(r["broken"] for r in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())
