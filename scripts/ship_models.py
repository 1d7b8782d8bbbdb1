"""Pick each run's checkpoint on validation seeds and copy it to models/.

    python scripts/ship_models.py [runs/u_trap_lambda ...]

For each run directory, the pure law, ``best_model.zip`` (the checkpoint training kept) and
``model.zip`` (final) are evaluated on 100 validation episodes seeded from the recipe's
``eval.seed`` (100000+, never the results' test seeds 1000+; procedural layouts from the
held-out split, as the run's ``config.yaml`` says), and the pick follows training's own rule
(:func:`formation_env.agents.train.select_checkpoint`, the pure law first): the highest success
among the models colliding at most ``eval.collision_budget`` more often than the pure law,
fewer collisions breaking ties, then the final model. A run whose models both fall short is
reported and not shipped (the law itself needs no model), and an earlier shipped model of
that recipe is removed. The pick is copied to
``models/<recipe>.zip`` with its learning curve ``models/<recipe>.eval.csv`` and resolved
``models/<recipe>.config.yaml``.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import yaml  # noqa: E402
from formation_env.agents.evaluate import evaluate, summarize  # noqa: E402
from formation_env.agents.train import select_checkpoint  # noqa: E402

from formation_env import load_config  # noqa: E402


def main(runs: list[str]) -> None:
    out = ROOT / "models"
    out.mkdir(exist_ok=True)
    dirs = [Path(r) for r in runs] or sorted((ROOT / "runs").glob("*_*"))
    for run in dirs:
        recipe = yaml.safe_load((run / "recipe.yaml").read_text())
        cfg = load_config(run / "config.yaml")
        budget = recipe["eval"].get("collision_budget", 0.05)
        history, names = [], []
        for k, name in enumerate(("pure", "best_model.zip", "model.zip")):
            spec = name if name == "pure" else str(run / name)
            if name != "pure" and not (run / name).is_file():
                continue
            s = summarize(evaluate(cfg, spec, episodes=100, seed=recipe["eval"]["seed"]), cfg.name, name)
            history.append((k, s.success_rate[0], s.collision_rate[0]))
            names.append(name)
        scores = {n: f"success {h[1]:.2f} collisions {h[2]:.2f}" for n, h in zip(names, history)}
        pick = names[select_checkpoint(history, budget)]
        if pick == "pure":
            stale = [f for f in (".zip", ".eval.csv", ".config.yaml") if (out / f"{recipe['name']}{f}").is_file()]
            for f in stale:  # an earlier model of this recipe would otherwise stay in the results
                (out / f"{recipe['name']}{f}").unlink()
            print(f"{recipe['name']}: validation {scores} -> no model beats the pure law; not shipped"
                  + (f" (removed the earlier models/{recipe['name']}.*)" if stale else ""))
            continue
        shutil.copy(run / pick, out / f"{recipe['name']}.zip")
        shutil.copy(run / "eval.csv", out / f"{recipe['name']}.eval.csv")
        shutil.copy(run / "config.yaml", out / f"{recipe['name']}.config.yaml")
        print(f"{recipe['name']}: validation {scores} -> shipped {pick}")


if __name__ == "__main__":
    main(sys.argv[1:])
