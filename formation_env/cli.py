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
from typing import Any, NamedTuple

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
        help="overlays to draw: heatmap contours span velocity lidar markers text legend, or "
        "all / none (default: markers text legend)",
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
    from formation_env.agents.policies import make_policy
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


# ----------------------------------------------------------------------------- train


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        help="scenario name or YAML path (with --mode; default recipe configs/train/<scenario>_<mode>.yaml)",
    )
    p.add_argument(
        "--mode",
        choices=("lambda", "shaping", "velocity"),
        default=None,
        help="control mode (default lambda)",
    )
    p.add_argument(
        "--recipe",
        help="a training recipe name (configs/train/) or YAML path instead of --scenario/--mode",
    )
    p.add_argument(
        "--timesteps", type=int, default=None, help="total environment transitions (robot steps)"
    )
    p.add_argument(
        "--num-envs", type=int, default=None, help="batched envs (each has N robot sub-envs)"
    )
    p.add_argument("--seed", type=int, default=None, help="training seed")
    p.add_argument(
        "--out",
        default=None,
        help="run directory (default runs/<name> in the current directory; <name> is the "
        "recipe's, or <scenario>_<mode> with the YAML file's stem for a scenario path)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the run already in the run directory (default: refuse to overwrite it)",
    )
    p.add_argument(
        "--backend",
        choices=(*TRAIN_BACKENDS, "rllib"),
        default="sb3",
        help="training library: sb3 (default: stable-baselines3 PPO on the batched VecEnv) or "
        "rllib (Ray RLlib PPO; needs formation_env[rllib])",
    )
    p.add_argument(
        "--num-env-runners",
        type=int,
        default=0,
        help="rllib: env runner processes (0: sample in the driver; default 0)",
    )
    p.add_argument(
        "--central-critic",
        action="store_true",
        help="rllib: value function on the global state() (centralised critic)",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        help="rllib: join this Ray cluster (default: $RAY_ADDRESS, else a local Ray)",
    )
    _add_progress_argument(p)


def _add_progress_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar on stderr (default: on when stderr is a terminal)",
    )


def _progress(flag: bool | None) -> bool:
    """``--progress`` / ``--no-progress``, else on exactly when stderr is a terminal."""
    if flag is not None:
        return flag
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # a replaced or closed stream
        return False


def _status(message: str) -> None:
    """A line on stderr saying what the command is doing (so a long step never sits silent)."""
    print(f"formation-env: {message}", file=sys.stderr, flush=True)


def _is_yaml_path(spec: str) -> bool:
    from pathlib import Path

    return spec.endswith((".yaml", ".yml")) or Path(spec).is_file()


def _resolve_recipe(args: argparse.Namespace):
    from pathlib import Path

    from formation_env.agents.train import list_recipes, load_recipe

    changes = {"timesteps": args.timesteps, "num_envs": args.num_envs, "seed": args.seed}
    for name, v in changes.items():
        if v is not None and v < (0 if name == "seed" else 1):
            raise ConfigError(f"--{name.replace('_', '-')}: expected a positive integer, got {v}")
    if args.recipe:
        if args.mode:
            changes["mode"] = args.mode
        return load_recipe(args.recipe, **changes)
    if not args.scenario:
        raise ConfigError("train: give --scenario (and --mode) or --recipe")
    mode = args.mode or "lambda"
    scenario = args.scenario
    if _is_yaml_path(scenario):
        # a file: the run is named by its stem, and the recipe keeps the absolute path so the
        # saved recipe.yaml loads from anywhere; a shipped recipe of that name is not used
        name = f"{Path(scenario).stem}_{mode}"
        scenario = str(Path(scenario).resolve())
    else:
        name = f"{scenario}_{mode}"
        if name in list_recipes():
            return load_recipe(name, **changes)
    return load_recipe({"name": name, "scenario": scenario, "mode": mode}, **changes)


def _train_sb3(recipe, out, *, progress_bar: bool):
    from formation_env.agents.train import train

    return train(recipe, out, progress_bar=progress_bar)


def _plan_sb3(recipe):
    from formation_env.agents.train import plan_training

    return plan_training(recipe)


class TrainBackend(NamedTuple):
    """A training library behind ``train --backend NAME``."""

    #: recipe -> what will be trained, with ``describe()`` (steps, and any rounding and why)
    plan: Callable[[Any], Any]
    #: (recipe, run directory, progress_bar=) -> path of the best model
    train: Callable[..., Any]


TRAIN_BACKENDS: dict[str, TrainBackend] = {"sb3": TrainBackend(_plan_sb3, _train_sb3)}


def run_train(args: argparse.Namespace) -> int:
    """Train PPO with a shared policy (saves the model, logs, resolved config and versions)."""
    from pathlib import Path

    from formation_env.agents.train import prepare_run_dir

    recipe = _resolve_recipe(args)
    if args.backend == "rllib":
        return _run_train_rllib(args, recipe)
    # relative to the current directory, whatever directory the scenario file lives in
    out = Path(args.out) if args.out else Path("runs") / recipe.name
    backend = TRAIN_BACKENDS[args.backend]
    plan = backend.plan(recipe)
    replaced = prepare_run_dir(out, force=args.force)  # refuses an earlier run unless --force
    print(
        f"training {recipe.name}: {plan.describe()} on {recipe.scenario} ({recipe.mode}) -> {out}",
        flush=True,
    )
    if replaced:
        print(f"--force: the earlier run in {out} was removed", flush=True)
    _status(f"building {recipe.num_envs} envs and the {args.backend} model")
    best = backend.train(recipe, out, progress_bar=_progress(args.progress))
    print(f"best model: {best}; evaluation log: {out / 'eval.csv'}")
    return 0


def _run_train_rllib(args: argparse.Namespace, recipe) -> int:
    from pathlib import Path

    from formation_env.agents.rllib import train_rllib
    from formation_env.agents.train import prepare_run_dir

    if args.num_env_runners < 0:
        raise ConfigError(
            f"--num-env-runners: expected a non-negative integer, got {args.num_env_runners}"
        )
    out = Path(args.out) if args.out else Path("runs") / f"{recipe.name}_rllib"
    if prepare_run_dir(out, force=args.force):
        print(f"--force: the earlier run in {out} was removed", flush=True)
    print(
        f"training {recipe.name} with RLlib: {recipe.timesteps:,} steps on {recipe.scenario} "
        f"({recipe.mode}), {args.num_env_runners} env runner(s)"
        + (", centralised critic" if args.central_critic else "")
        + f" -> {out}"
    )
    ckpt = train_rllib(
        recipe,
        out,
        num_env_runners=args.num_env_runners,
        central_critic=args.central_critic,
        address=args.ray_address,
        verbose=_progress(args.progress),
    )
    print(f"checkpoint: {ckpt}; evaluation: {out / 'eval.csv'}")
    return 0


# ----------------------------------------------------------------------------- eval


def add_eval_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        default=None,
        help="scenario name or YAML path (default: the config.yaml saved next to a model --policy)",
    )
    p.add_argument(
        "--policy",
        default="pure",
        help="pure | random | heuristic | path to a model .zip | an RLlib checkpoint directory "
        "(default pure)",
    )
    p.add_argument("--episodes", type=int, default=100, help="episodes (default 100)")
    p.add_argument(
        "--seed", type=int, default=0, help="episode k uses reset seed SEED + k (default 0)"
    )
    p.add_argument("--csv", default=None, help="write per-episode results to this CSV file")
    p.add_argument("--markdown", default=None, help="write the summary table to this Markdown file")
    p.add_argument("--video", default=None, help="also write the first episode to this .mp4/.gif")
    p.add_argument(
        "--set", action="append", metavar="PATH=VALUE", help="override a config field (repeatable)"
    )
    _add_progress_argument(p)


def _eval_scenario(scenario: str | None, policy: str):
    if scenario is not None:
        return scenario
    from pathlib import Path

    from formation_env.agents.policies import saved_config

    if policy.startswith("ensemble:"):  # the first member's saved config (members share one)
        policy = policy.split(":")[-1].split(",")[0]
    saved = (
        saved_config(policy)
        if policy.endswith((".zip", ".ensemble.yaml")) or Path(policy).is_dir()
        else None
    )
    if saved is not None:
        return str(saved)
    raise ConfigError("--scenario: required (no config saved next to the policy to take it from)")


def run_eval(args: argparse.Namespace) -> int:
    """Evaluate a policy on seeded episodes: success, collisions, formation error, residuals, time, return."""
    from pathlib import Path

    from formation_env import load_config
    from formation_env.agents.evaluate import evaluate, summarize, summary_table, write_csv

    if args.episodes < 1:
        raise ConfigError(f"--episodes: expected a positive integer, got {args.episodes}")
    for flag, path in (("--csv", args.csv), ("--markdown", args.markdown)):
        if path is not None and not Path(path).resolve().parent.is_dir():
            raise ConfigError(f"{flag}: directory of {path} does not exist")
    if args.video is not None:
        from formation_env.render import check_output_path

        check_output_path(args.video)
    scenario = _eval_scenario(args.scenario, args.policy)
    cfg = load_config(scenario, _parse_set(args.set) or None)
    from formation_env.agents.policies import make_policy

    if args.policy.endswith(".zip"):
        _status(f"loading the model {args.policy} (stable-baselines3, PyTorch)")
    policy = make_policy(args.policy, seed=args.seed)
    _status(f"running {args.episodes} seeded episodes of {cfg.name}")
    results = evaluate(
        cfg, policy, episodes=args.episodes, seed=args.seed, progress=_progress(args.progress)
    )
    label = Path(args.policy).stem if args.policy.endswith(".zip") else args.policy
    if args.policy.startswith("ensemble:") or args.policy.endswith(".ensemble.yaml"):
        label = policy.name
    elif Path(args.policy).is_dir():  # an RLlib checkpoint: runs/<name>/checkpoint
        label = Path(args.policy).resolve().parent.name
    table = summary_table([summarize(results, cfg.name, label)])
    print(table)
    if args.csv:
        write_csv(results, args.csv)
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")
    if args.video:
        from formation_env import parallel_env
        from formation_env.agents.policies import make_policy
        from formation_env.render import record_episode

        env = parallel_env(cfg)
        rec = record_episode(
            env, make_policy(args.policy, seed=args.seed), args.video, seed=args.seed
        )
        print(f"wrote {rec.path}")
    return 0


# ----------------------------------------------------------------------------- demo


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--recipe", default="demo", help="training recipe (default: demo, a short u_trap run)"
    )
    p.add_argument(
        "--timesteps", type=int, default=None, help="override the recipe's training steps"
    )
    p.add_argument(
        "--episodes", type=int, default=32, help="evaluation episodes per policy (default 32)"
    )
    p.add_argument("--out", default="runs/demo", help="run directory (default runs/demo)")


def run_demo(args: argparse.Namespace) -> int:
    """The main job: train a short PPO run, evaluate it against the baselines, print the table, write a video."""
    import time
    from pathlib import Path

    from formation_env import load_config, parallel_env
    from formation_env.agents.evaluate import evaluate, summarize, summary_table
    from formation_env.agents.policies import make_policy
    from formation_env.agents.train import load_recipe, plan_training, prepare_run_dir, train
    from formation_env.render import check_output_path, record_episode

    out = Path(args.out)
    recipe = load_recipe(args.recipe, timesteps=args.timesteps)
    plan = plan_training(recipe)
    # the demo is meant to be rerun: it replaces its earlier run, and says so
    if prepare_run_dir(out, force=True):
        print(f"replacing the earlier run in {out}", flush=True)
    video = check_output_path(out / "episode.mp4")
    t0 = time.time()
    print(
        f"[1/3] training PPO ({recipe.mode}) on {recipe.scenario}: {plan.describe()} -> {out}",
        flush=True,
    )
    best = train(recipe, out, progress_bar=True)
    print(f"      trained in {time.time() - t0:.0f} s", flush=True)
    cfg = load_config(recipe.scenario, recipe.scenario_overrides())
    rows = []
    print(f"[2/3] evaluating on {args.episodes} held-out seeded episodes", flush=True)
    for spec, label in (("pure", "pure law"), ("heuristic", "heuristic"), (str(best), "PPO")):
        rows.append(
            summarize(
                evaluate(
                    cfg, spec, episodes=args.episodes, seed=recipe.eval.seed, progress=_progress(None)
                ),
                cfg.name,
                label,
            )
        )
    table = summary_table(rows)
    print(table)
    (out / "results.md").write_text(table + "\n")
    print("[3/3] recording the learned policy", flush=True)
    env = parallel_env(cfg)
    rec = record_episode(env, make_policy(str(best)), video, seed=recipe.eval.seed)
    print(
        f"wrote {rec.path} ({rec.num_frames} frames; success {'yes' if rec.success else 'no'}); "
        f"table in {out / 'results.md'}; total {time.time() - t0:.0f} s"
    )
    return 0


# ----------------------------------------------------------------------------- bench


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "which",
        choices=("law", "world", "env", "vec", "render", "rllib", "peers", "profile"),
        help="which benchmark script to run (peers: issue 15's table beside MPE2, VMAS, navground, "
        "JaxMARL; profile: one step split into its phases)",
    )
    p.add_argument("rest", nargs=argparse.REMAINDER, help="arguments passed to the script")


def run_bench(args: argparse.Namespace) -> int:
    """Run one of the benchmark scripts in benchmarks/ (a source checkout is needed)."""
    import runpy
    from pathlib import Path

    name = "profile_step.py" if args.which == "profile" else f"bench_{args.which}.py"
    script = Path(__file__).resolve().parent.parent / "benchmarks" / name
    if not script.is_file():
        raise ConfigError(f"bench: {script} not found (benchmarks ship with the source checkout)")
    sys.argv = [str(script), *args.rest]
    runpy.run_path(str(script), run_name="__main__")
    return 0


# ----------------------------------------------------------------------------- entry point

#: name -> (add_arguments, run). A subcommand's help is the first line of its run's docstring.
COMMANDS: dict[str, tuple[AddArguments, Run]] = {
    "render": (add_render_arguments, run_render),
    "train": (add_train_arguments, run_train),
    "eval": (add_eval_arguments, run_eval),
    "demo": (add_demo_arguments, run_demo),
    "bench": (add_bench_arguments, run_bench),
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
