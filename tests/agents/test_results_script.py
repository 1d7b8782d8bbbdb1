"""scripts/make_results.py runs end to end on a tiny budget (into a temporary directory)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_make_results_on_two_episodes(tmp_path):
    cmd = [sys.executable, str(ROOT / "scripts" / "make_results.py"), "--episodes", "2", "--out", str(tmp_path),
           "--scenarios", "u_trap,procedural_traps", "--no-stills"]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600)
    text = (tmp_path / "results.md").read_text()
    assert "## procedural_traps" in text and "## u_trap" in text
    assert "| u_trap | heuristic, 5 m lidar | 2 |" in text
    assert "held-out split" in text
    assert (tmp_path / "results" / "procedural_traps__heuristic.csv").is_file()
    assert (tmp_path / "results" / "curves_u_trap.png").is_file()  # from the shipped eval.csv
