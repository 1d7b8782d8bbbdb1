"""The ``formation-env`` command line.

    formation-env render --scenario corridor --policy pure --out episode.mp4 --max-steps 200

Subcommands live in :data:`COMMANDS`, a dict of name -> (add_arguments, run): ``add_arguments``
fills the subcommand's ``argparse`` parser, ``run`` takes the parsed namespace and returns
the exit code. Adding ``train``, ``eval``, ``demo`` or ``bench`` is one entry each. Every
:class:`~formation_env.errors.FormationError` becomes a one-line message on stderr and exit
code 2, raised by argument checks before any env is built.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

from formation_env.errors import ConfigError, FormationError

__all__ = ["COMMANDS", "build_parser", "main"]

AddArguments = Callable[[argparse.ArgumentParser], None]
Run = Callable[[argparse.Namespace], int]


def _parse_set(items: Sequence[str] | None) -> dict[str, Any]:
    """``--set a.b=value`` pairs as config overrides; values are parsed as YAML (``2.0``, ``[1, 2]``)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set: expected dotted.path=value, got {item!r}")
        try:
            out[key] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {key}: value {value!r} is not valid YAML ({exc})") from None
    return out


# ----------------------------------------------------------------------------- render


def add_render_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario", required=True, help="scenario name (see configs/) or path to a YAML file"
    )
    p.add_argument(
        "--policy",
        default="pure",
        help="'pure' (zero actions: the pure law), 'random', 'heuristic', or a path to a "
        "stable-baselines3 PPO model zip used as a shared per-agent policy (default: pure)",
    )
    p.add_argument(
        "--out", default="episode.mp4", help="output video, .mp4 or .gif (default: episode.mp4)"
    )
    p.add_argument("--seed", type=int, default=0, help="reset seed (default: 0)")
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="stop after this many steps (default: episode end)",
    )
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="video frame rate (default: the scenario's render.fps)",
    )
    p.add_argument(
        "--size", type=int, nargs=2, metavar=("W", "H"), default=None, help="frame size in pixels"
    )
    p.add_argument(
        "--overlays",
        nargs="*",
        default=None,
        metavar="NAME",
        help="overlays to draw: heatmap contours span velocity lidar markers text, or all / none "
        "(default: markers text)",
    )
    p.add_argument(
        "--trail-length", type=int, default=60, help="trail length in frames (0: no trails)"
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="override a config field, e.g. --set law.v_max=2.0 (repeatable)",
    )


def run_render(args: argparse.Namespace) -> int:
    from agents.policies import make_policy
    from formation_env.render import (
        check_fps,
        check_output_path,
        check_overlays,
        check_size,
        record_episode,
    )
    from formation_env.render.errors import RenderError

    # every cheap check first: a typo must not cost an env build or an episode
    size = None if args.size is None else check_size(tuple(args.size), "--size")
    fps = None if args.fps is None else check_fps(args.fps, "--fps")
    if args.max_steps is not None and args.max_steps < 1:
        raise RenderError(f"--max-steps: expected a positive integer, got {args.max_steps}")
    if args.trail_length < 0:
        raise RenderError(
            f"--trail-length: expected a non-negative integer, got {args.trail_length}"
        )
    overlays: Any = None
    if args.overlays is not None:
        overlays = (
            args.overlays[0]
            if len(args.overlays) == 1 and args.overlays[0] in ("all", "none")
            else args.overlays
        )
        overlays = check_overlays(overlays)
    out = check_output_path(args.out)
    overrides = _parse_set(args.set)
    # shared per-agent policies (the agents layer): an SB3 zip loads here, before the env is built
    policy = make_policy(args.policy, seed=args.seed)

    from formation_env import load_config, parallel_env

    cfg = load_config(args.scenario, overrides or None)
    env = parallel_env(cfg)
    try:
        rec = record_episode(
            env,
            policy,
            out,
            fps=fps,
            seed=args.seed,
            max_steps=args.max_steps,
            overlays=overlays,
            size=size,
            trail_length=args.trail_length,
        )
    finally:
        env.close()
    w, h = rec.size
    print(
        f"wrote {rec.path}: {rec.num_frames} frames, {w}x{h} px at {rec.fps:g} fps; "
        f"{rec.steps} steps, return {rec.episode_return:+.3f}, success {'yes' if rec.success else 'no'}"
    )
    return 0


# ----------------------------------------------------------------------------- entry point

#: name -> (add_arguments, run). A subcommand's help is the first line of its run's docstring.
COMMANDS: dict[str, tuple[AddArguments, Run]] = {
    "render": (add_render_arguments, run_render),
}
run_render.__doc__ = "Run one episode and write it as an mp4 or gif."


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation-env", description="Multi-robot formation environments: tools."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (add_arguments, run) in COMMANDS.items():
        help_text = (run.__doc__ or "").strip().splitlines()[0] if run.__doc__ else None
        p = sub.add_parser(name, help=help_text, description=help_text)
        add_arguments(p)
        p.set_defaults(_run=run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the subcommand, return its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
    except FormationError as exc:
        print(f"formation-env {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"formation-env {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
