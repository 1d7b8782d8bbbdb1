"""Write one still per scenario to docs/stills/<name>.png (the pictures docs/rendering.md shows).

    python scripts/make_stills.py [--steps K] [--out-dir docs/stills] [--overlays NAME ...]

Each still is the frame after K steps (default 100) of the pure law (zero actions) from
reset(seed=0), rendered every step so the trails show the path so far, with the φ_ext heat
map and contours, the span-direction arrows h, markers and the text panel.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import formation_env
from formation_env.render import record_episode
from formation_env.render._backend import load_imageio

DEFAULT_OVERLAYS = ["heatmap", "contours", "span", "markers", "text"]


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--steps", type=int, default=100, help="pure-law steps before the still (default 100)"
    )
    ap.add_argument(
        "--out-dir", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "stills"
    )
    ap.add_argument("--overlays", nargs="*", default=DEFAULT_OVERLAYS, metavar="NAME")
    ap.add_argument(
        "--scenarios", nargs="*", default=None, metavar="NAME", help="default: all shipped"
    )
    args = ap.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    iio = load_imageio()
    for name in args.scenarios or formation_env.list_scenarios():
        frames = record_episode(name, "pure", max_steps=args.steps, seed=0, overlays=args.overlays)
        path = args.out_dir / f"{name}.png"
        iio.imwrite(path, frames[-1])
        h, w = frames.shape[1:3]
        print(f"{path}: {w}x{h}, after {len(frames) - 1} steps")


if __name__ == "__main__":
    main()
