"""Evaluate every baseline on every scenario and the shipped PPO models; write docs/results.md.

    python scripts/make_results.py [--episodes 100] [--seed 1000]

Episodes are seeded ``seed + k`` (held out from training, whose envs start at seeds 0..15 and
whose periodic evaluation uses 100000+). For the three trained scenarios every policy runs on
the training recipe's config (same observations — lidar — and reward, so returns compare);
the other scenarios use their shipped configs. Per-episode results go to
``docs/results/<scenario>__<policy>.csv``; learning curves (from ``runs/<recipe>/eval.csv``
when those runs exist) to ``docs/results/curves_<scenario>.png``.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from formation_env.agents.evaluate import evaluate, summarize, summary_table, write_csv  # noqa: E402
from formation_env.agents.train import load_recipe  # noqa: E402

from formation_env import list_scenarios, load_config  # noqa: E402

TRAINED = ("u_trap", "corridor", "unicycle_line")
MODES = ("lambda", "shaping")


def model_path(scenario: str, mode: str) -> Path:
    return ROOT / "models" / f"{scenario}_{mode}.zip"


def curves(scenario: str, out: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=110)
    drawn = False
    for mode in MODES:
        f = ROOT / "runs" / f"{scenario}_{mode}" / "eval.csv"
        if not f.is_file():
            f = ROOT / "models" / f"{scenario}_{mode}.eval.csv"
        if not f.is_file():
            continue
        rows = list(csv.DictReader(f.open()))
        ax.plot([int(r["timesteps"]) for r in rows], [float(r["success_rate"]) for r in rows], marker="o", ms=3,
                label=f"PPO ({mode})")
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("training transitions (robot steps)")
    ax.set_ylabel("success rate (32 held-out episodes)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(scenario)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = out / f"curves_{scenario}.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def policy_still(scenario: str, out: Path) -> Path | None:
    """The last frame of a PPO λ episode (trails show its path), if a model is shipped."""
    model = model_path(scenario, "lambda")
    if not model.is_file():
        return None
    import imageio.v3 as iio
    from formation_env.agents.policies import make_policy

    from formation_env import parallel_env
    from formation_env.render import record_episode

    cfg = load_config(scenario, load_recipe(f"{scenario}_lambda").scenario_overrides())
    frames = record_episode(parallel_env(cfg), make_policy(str(model)), None, seed=1000, trail_length=400,
                            overlays=["markers", "text"])
    path = out / f"still_{scenario}_ppo_lambda.png"
    iio.imwrite(path, frames[-1])
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args()
    out = ROOT / "docs" / "results"
    out.mkdir(parents=True, exist_ok=True)
    sections = []
    for scenario in list_scenarios():
        trained = scenario in TRAINED
        cfg = load_config(scenario, load_recipe(f"{scenario}_lambda").scenario_overrides()) if trained else load_config(scenario)
        policies = [("pure", "pure", cfg), ("random", "random", cfg), ("heuristic", "heuristic", cfg)]
        if trained:
            for mode in MODES:
                p = model_path(scenario, mode)
                if p.is_file():
                    mcfg = load_config(scenario, load_recipe(f"{scenario}_{mode}").scenario_overrides())
                    policies.append((f"PPO {mode}", str(p), mcfg))
        rows = []
        for label, spec, c in policies:
            res = evaluate(c, spec, episodes=args.episodes, seed=args.seed)
            write_csv(res, out / f"{scenario}__{label.replace(' ', '_')}.csv")
            rows.append(summarize(res, scenario, label))
            print(f"{scenario:16s} {label:14s} success {rows[-1].success_rate[0]:.2f}", flush=True)
        curve = curves(scenario, out) if trained else None
        sections.append((scenario, summary_table(rows), curve))
    lines = [
        "# Results",
        "",
        f"Every baseline on every scenario, {args.episodes} seeded episodes each (episode k starts from "
        f"`reset(seed={args.seed} + k)`; training never used these seeds). Brackets are 95% confidence "
        "intervals (Wilson for rates, normal approximation for means). Regenerate with "
        "`python scripts/make_results.py`; `tests/agents/test_shipped_models.py` re-evaluates the shipped "
        "models on the first seeds and checks these files.",
        "",
        "For `u_trap`, `corridor` and `unicycle_line` every policy runs on the training recipe's config "
        "(`configs/train/<scenario>_lambda.yaml`: 16 lidar rays in the observation, geodesic progress reward), "
        "so returns compare within a table; the PPO shaping models use their own recipe's config. "
        "Returns of different scenarios do not compare. `moving_goal` does not end on success: its success "
        "column counts episodes that end within tolerance of the moving goal. No model was trained for the "
        "other five scenarios; their rows are the three baselines.",
        "",
    ]
    for scenario, table, curve in sections:
        lines += [f"## {scenario}", "", table, ""]
        still = policy_still(scenario, out)
        pics = [f"![{scenario}, pure law](stills/{scenario}.png)"]
        if still is not None:
            pics.append(f"![{scenario}, PPO λ]({still.relative_to(ROOT / 'docs').as_posix()})")
        if curve is not None:
            pics.append(f"![learning curves]({curve.relative_to(ROOT / 'docs').as_posix()})")
        lines += [" ".join(pics), ""]
    (ROOT / "docs" / "results.md").write_text("\n".join(lines))
    print("wrote docs/results.md")


if __name__ == "__main__":
    main()
