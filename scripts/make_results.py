"""Evaluate every baseline on every scenario and the shipped PPO models; write docs/results.md.

    python scripts/make_results.py [--episodes 100] [--seed 1000] [--out docs] [--scenarios a,b [--update]]

Episodes are seeded ``seed + k`` (held out from training, whose envs start at seeds 0..15 and
whose periodic evaluation uses 100000+). For the trained scenarios every policy runs on the
training recipe's config (same observations — lidar — and reward, so returns compare); the
other scenarios use their shipped configs. ``procedural_traps`` draws a new layout per
episode from the held-out split (odd layout seeds; training draws even ones), so its table is
on 100 layouts no model ever met. ``u_trap`` also gets the heuristic with a 5 m lidar, the
range at which it sees the trap before the team reaches its mouth. Per-episode results go to
``<out>/results/<scenario>__<policy>.csv``; learning curves (success and collision rate of
every periodic evaluation, from ``runs/<recipe>/eval.csv`` when those runs exist, else
``models/<recipe>.eval.csv``) to ``<out>/results/curves_<scenario>.png``. If ``runs/demo``
holds a trained demo, a section evaluates it against the baselines on the same seeds and
prints the README's demo sentence with its collision count.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from formation_env.agents.evaluate import evaluate, summarize, summary_table, write_csv  # noqa: E402
from formation_env.agents.train import evaluation_config, load_recipe  # noqa: E402

from formation_env import list_scenarios, load_config  # noqa: E402

TRAINED = ("u_trap", "corridor", "unicycle_line", "procedural_traps")
MODES = ("lambda", "shaping")
#: extra baseline rows: (scenario, label, policy, config overrides on top of the table's)
EXTRA = [("u_trap", "heuristic, 5 m lidar", "heuristic", {"observation.lidar.range": 5.0})]
#: shipped ensembles (``models/<recipe>.ensemble.yaml``), evaluated on the table's config:
#: (scenario, label, manifest)
ENSEMBLES = [("procedural_traps", "PPO lambda ensemble", ROOT / "models" / "procedural_traps_lambda.ensemble.yaml")]


def model_path(scenario: str, mode: str) -> Path:
    return ROOT / "models" / f"{scenario}_{mode}.zip"


def recipe_config(scenario: str, mode: str):
    """The scenario as recipe ``<scenario>_<mode>`` trains it, evaluated on held-out layouts."""
    return evaluation_config(load_config(scenario, load_recipe(f"{scenario}_{mode}").scenario_overrides()))


def eval_history(scenario: str, mode: str) -> Path | None:
    for f in (ROOT / "runs" / f"{scenario}_{mode}" / "eval.csv", ROOT / "models" / f"{scenario}_{mode}.eval.csv"):
        if f.is_file():
            return f
    return None


def _plot_histories(lines: list[tuple[Path, str, str]], title: str, xlabel: str, ylabel: str, path: Path,
                    ncol: int = 1) -> Path | None:
    """Success (solid) and collision rate (dashed) of every periodic evaluation in each
    ``eval.csv`` of ``lines`` (path, colour, label); ``None`` if there is none."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    drawn = False
    for f, colour, label in lines:
        if not f.is_file():
            continue
        rows = list(csv.DictReader(f.open()))
        steps = [int(r["timesteps"]) / 1e6 for r in rows]
        ax.plot(steps, [float(r["success_rate"]) for r in rows], marker="o", ms=2, lw=1, color=colour, label=label)
        ax.plot(steps, [float(r["collision_rate"]) for r in rows], ls="--", lw=0.8, color=colour)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel + "\nsolid: success, dashed: collisions", fontsize=8)
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=max(ncol, 1), loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def curves(scenario: str, out: Path) -> Path | None:
    """Success (solid) and collision rate (dashed) of every periodic evaluation of each mode."""
    lines = [(f, f"C{k}", f"PPO ({mode})") for k, mode in enumerate(MODES) if (f := eval_history(scenario, mode))]
    return _plot_histories(
        lines, scenario, "million robot steps of training (the first point: the initial policy, the pure law)",
        "rate (held-out validation episodes)", out / f"curves_{scenario}.png", ncol=2,
    )  # fmt: skip


def ensemble_curves(scenario: str, manifest: Path, out: Path) -> Path | None:
    """The learning curves of every member of a shipped ensemble (``<member>.eval.csv`` beside it)."""
    from formation_env.agents.policies import ensemble_members

    members, _ = ensemble_members(manifest)
    lines = [(m.with_name(f"{m.stem}.eval.csv"), f"C{k}", m.stem) for k, m in enumerate(members)]
    return _plot_histories(
        lines, f"{scenario}: the ensemble's members", "million robot steps of training",
        "rate (64 validation layouts)", out / f"curves_{scenario}_ensemble.png", ncol=3,
    )  # fmt: skip


def policy_still(scenario: str, out: Path, seed: int) -> Path | None:
    """The last frame of a PPO λ episode (trails show its path), if a model is shipped."""
    model = model_path(scenario, "lambda")
    if not model.is_file():
        return None
    import imageio.v3 as iio
    from formation_env.agents.policies import make_policy

    from formation_env import parallel_env
    from formation_env.render import record_episode

    frames = record_episode(parallel_env(recipe_config(scenario, "lambda")), make_policy(str(model)), None,
                            seed=seed, trail_length=400, overlays=["markers", "text"])
    path = out / f"still_{scenario}_ppo_lambda.png"
    iio.imwrite(path, frames[-1])
    return path


def demo_section(episodes: int, seed: int, out: Path) -> list[str]:
    """The demo's model (``runs/demo``) against the baselines, on the results' seeds.

    Not on the demo's own evaluation seeds (``eval.seed`` + k): training picked its checkpoint
    on those, so they are no longer held out for it.
    """
    best = ROOT / "runs" / "demo" / "best_model.zip"
    if not best.is_file():
        return []
    recipe = load_recipe("demo")
    cfg = evaluation_config(load_config(recipe.scenario, recipe.scenario_overrides()))
    rows = []
    for label, spec in (("PPO (demo)", str(best)), ("pure", "pure"), ("heuristic", "heuristic")):
        res = evaluate(cfg, spec, episodes=episodes, seed=seed)
        write_csv(res, out / f"demo__{label.split()[0]}.csv")
        rows.append(summarize(res, recipe.scenario, label))
    ok = [round(s.success_rate[0] * episodes) for s in rows]
    hit = [round(s.collision_rate[0] * episodes) for s in rows]
    n = episodes
    sentence = (
        f"PPO reached the goal in {ok[0]}/{n} held-out episodes and collided in {hit[0]}/{n}; "
        f"the pure law reached it in {ok[1]}/{n} ({hit[1]}/{n} with collisions), the heuristic in "
        f"{ok[2]}/{n} ({hit[2]}/{n})"
    )
    print("README demo sentence:", sentence, flush=True)
    return [
        "## demo",
        "",
        f"`formation-env demo`'s model (`runs/demo/best_model.zip`, recipe `configs/train/demo.yaml`) on "
        f"{n} episodes seeded {seed} + k (its checkpoint was picked on seeds {recipe.eval.seed} + k). "
        f"For the README: {sentence}.",
        "",
        summary_table(rows),
        "",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--out", default=str(ROOT / "docs"), help="directory of results.md (default docs/)")
    ap.add_argument("--scenarios", default=None, help="comma-separated subset (default: all)")
    ap.add_argument("--no-stills", action="store_true", help="skip the PPO stills (no rendering)")
    ap.add_argument(
        "--update",
        action="store_true",
        help="with --scenarios: rewrite only those scenarios' sections of the existing results.md",
    )
    args = ap.parse_args()
    if args.update and args.scenarios is None:
        ap.error("--update needs --scenarios")
    docs = Path(args.out)
    out = docs / "results"
    out.mkdir(parents=True, exist_ok=True)
    names = list_scenarios() if args.scenarios is None else args.scenarios.split(",")
    sections = []
    for scenario in names:
        trained = scenario in TRAINED
        cfg = recipe_config(scenario, "lambda") if trained else load_config(scenario)
        policies = [("pure", "pure", cfg), ("random", "random", cfg), ("heuristic", "heuristic", cfg)]
        policies += [(label, spec, load_config(cfg, ov)) for s, label, spec, ov in EXTRA if s == scenario]
        if trained:
            for mode in MODES:
                p = model_path(scenario, mode)
                if p.is_file():
                    policies.append((f"PPO {mode}", str(p), recipe_config(scenario, mode)))
        policies += [(label, str(m), cfg) for s, label, m in ENSEMBLES if s == scenario and m.is_file()]
        rows = []
        for label, spec, c in policies:
            res = evaluate(c, spec, episodes=args.episodes, seed=args.seed)
            write_csv(res, out / f"{scenario}__{label.replace(' ', '_').replace(',', '')}.csv")
            rows.append(summarize(res, scenario, label))
            print(f"{scenario:16s} {label:22s} success {rows[-1].success_rate[0]:.2f} "
                  f"collision {rows[-1].collision_rate[0]:.2f}", flush=True)
        curve = curves(scenario, out) if trained else None
        extra = [ensemble_curves(scenario, m, out) for s_, _, m in ENSEMBLES if s_ == scenario and m.is_file()]
        sections.append((scenario, summary_table(rows), curve, [e for e in extra if e is not None]))
    lines = [
        "# Results",
        "",
        f"Every baseline on every scenario, {args.episodes} seeded episodes each (episode k starts from "
        f"`reset(seed={args.seed} + k)`; training never used these seeds). Brackets are 95% confidence "
        "intervals (Wilson for rates, normal approximation for means). Regenerate with "
        "`python scripts/make_results.py`; `tests/agents/test_shipped_models.py` re-evaluates the shipped "
        "models on the first seeds and checks these files.",
        "",
        "For `u_trap`, `corridor`, `unicycle_line` and `procedural_traps` every policy runs on the training "
        "recipe's config (`configs/train/<scenario>_lambda.yaml`: lidar in the observation, geodesic progress "
        "reward), so returns compare within a table; the PPO shaping models use their own recipe's config. "
        "Returns of different scenarios do not compare. `moving_goal` does not end on success: its success "
        "column counts episodes that end within tolerance of the moving goal. No model was trained for the "
        "other scenarios; their rows are the three baselines. Every model started as the pure law (zero "
        "action head) and its kept checkpoint is the best of its periodic held-out evaluations, the first of "
        "which is the initial policy (see `formation_env.agents.train.select_checkpoint`).",
        "",
        "`procedural_traps` draws a new layout every episode: here from the held-out split (odd layout seeds, "
        f"drawn from each episode's generator), so the {args.episodes} episodes are {args.episodes} layouts "
        "the models never met (training draws even layout seeds). The heuristic is the escape rule of "
        "`formation_env.agents.policies.HeuristicPolicy` (virtual sub-goals beside an obstacle the lidar "
        "shows blocking the way); `u_trap`'s recipes see 3 m, too short for it to turn before the trap's "
        "mouth, so `u_trap` also shows it with a 5 m lidar.",
        "",
    ]
    rendered = {}
    for scenario, table, curve, extra in sections:
        sec = [f"## {scenario}", "", table, ""]
        still = None if args.no_stills else policy_still(scenario, out, args.seed)
        pics = [f"![{scenario}, pure law](stills/{scenario}.png)"]
        if still is not None:
            pics.append(f"![{scenario}, PPO λ]({still.relative_to(docs).as_posix()})")
        if curve is not None:
            pics.append(f"![learning curves]({curve.relative_to(docs).as_posix()})")
        pics += [f"![the ensemble's members]({e.relative_to(docs).as_posix()})" for e in extra]
        rendered[scenario] = sec + [" ".join(pics), ""]
    if args.update:
        text = _replace_sections((docs / "results.md").read_text(), rendered)
    else:
        for scenario in rendered:
            lines += rendered[scenario]
        lines += demo_section(args.episodes, args.seed, out)
        text = "\n".join(lines)
    (docs / "results.md").write_text(text)
    print(f"wrote {docs / 'results.md'}")


def _replace_sections(text: str, sections: dict[str, list[str]]) -> str:
    """``text`` (a results.md) with the ``## <scenario>`` sections named in ``sections`` replaced
    (each up to the next ``## `` heading); a scenario without a section is added before the demo."""
    chunks: list[list[str]] = [[]]
    for line in text.split("\n"):
        if line.startswith("## "):
            chunks.append([])
        chunks[-1].append(line)
    done = set()
    for k, chunk in enumerate(chunks):
        name = chunk[0][3:].strip() if chunk and chunk[0].startswith("## ") else None
        if name in sections:
            chunks[k] = sections[name]
            done.add(name)
    missing = [sections[n] for n in sections if n not in done]
    at = next((k for k, c in enumerate(chunks) if c and c[0] == "## demo"), len(chunks))
    chunks[at:at] = missing
    return "\n".join(line for chunk in chunks for line in chunk)


if __name__ == "__main__":
    main()
