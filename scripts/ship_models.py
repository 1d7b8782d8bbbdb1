"""Pick each run's checkpoint on validation seeds and copy it to models/.

    python scripts/ship_models.py [runs/u_trap_lambda ...]

For each run directory, ``best_model.zip`` (best of the periodic 32-episode evaluations) and
``model.zip`` (final) are evaluated on 100 validation episodes seeded from the recipe's
``eval.seed`` (100000+, never the results' test seeds 1000+); the better one (ties: the
final model) is copied to ``models/<recipe>.zip`` with its learning curve
``models/<recipe>.eval.csv`` and resolved ``models/<recipe>.config.yaml``.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import yaml  # noqa: E402
from formation_env.agents.evaluate import evaluate, summarize  # noqa: E402

from formation_env import load_config  # noqa: E402


def main(runs: list[str]) -> None:
    out = ROOT / "models"
    out.mkdir(exist_ok=True)
    dirs = [Path(r) for r in runs] or sorted((ROOT / "runs").glob("*_*"))
    for run in dirs:
        recipe = yaml.safe_load((run / "recipe.yaml").read_text())
        cfg = load_config(run / "config.yaml")
        scores = {}
        for name in ("model.zip", "best_model.zip"):
            if (run / name).is_file():
                res = evaluate(cfg, str(run / name), episodes=100, seed=recipe["eval"]["seed"])
                scores[name] = summarize(res, cfg.name, name).success_rate[0]
        pick = max(scores, key=lambda k: (scores[k], k == "model.zip"))
        shutil.copy(run / pick, out / f"{recipe['name']}.zip")
        shutil.copy(run / "eval.csv", out / f"{recipe['name']}.eval.csv")
        shutil.copy(run / "config.yaml", out / f"{recipe['name']}.config.yaml")
        print(f"{recipe['name']}: validation success {scores} -> shipped {pick}")


if __name__ == "__main__":
    main(sys.argv[1:])
