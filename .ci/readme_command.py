"""Print one of the README's two commands, as a user would copy it.

``setup``: the command of the fenced block under "## Set up and run the main job", without its
last step (``&& formation-env demo``, the demo's training run, which CI does not need).
``tests``: the command of the fenced block under "## Run the tests".
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

HEADINGS = {"setup": "## Set up and run the main job", "tests": "## Run the tests"}
DEMO = " && formation-env demo"


def command(which: str) -> str:
    text = Path(__file__).resolve().parent.parent.joinpath("README.md").read_text(encoding="utf-8")
    start = text.index(HEADINGS[which] + "\n")
    block = re.search(r"```(?:bash|sh)\n(.*?)```", text[start:], flags=re.S)
    if block is None:
        raise SystemExit(f"README: no command block under {HEADINGS[which]!r}")
    lines = [ln for ln in block.group(1).strip().splitlines() if ln.strip() and not ln.startswith("#")]
    if len(lines) != 1:
        raise SystemExit(f"README: expected one command under {HEADINGS[which]!r}, got {lines}")
    cmd = lines[0].strip()
    if which == "setup":
        if not cmd.endswith(DEMO):
            raise SystemExit(f"README: the set-up command must end with {DEMO.strip()!r}: {cmd}")
        cmd = cmd[: -len(DEMO)]
    return cmd


if __name__ == "__main__":
    print(command(sys.argv[1]))
