"""Episodes to video: :func:`record_episode` runs a policy and writes mp4 / gif through imageio.

mp4 goes through imageio-ffmpeg's bundled ffmpeg (H.264, yuv420p); gif through Pillow.
Every argument is checked — fps, step budget, output path (suffix, directory, write
permission), policy — before the env is built or a step is taken.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.render import _backend
from formation_env.render.errors import MissingDependencyError, RenderError
from formation_env.render.frame import BACKGROUND, Renderer, _parallel, check_overlays

__all__ = [
    "VIDEO_SUFFIXES",
    "Recording",
    "check_fps",
    "check_output_path",
    "make_policy",
    "record_episode",
    "write_video",
]

VIDEO_SUFFIXES = (".mp4", ".gif")

Policy = Callable[[Mapping[str, np.ndarray]], Mapping[str, np.ndarray]]


@dataclass(frozen=True)
class Recording:
    """What :func:`record_episode` wrote: ``path``, ``num_frames``, frame ``size`` (W, H) [px],
    ``fps``, the ``steps`` taken, the team's ``episode_return`` and ``success``."""

    path: Path
    num_frames: int
    size: tuple[int, int]
    fps: float
    steps: int
    episode_return: float
    success: bool


def check_fps(fps: object, name: str = "fps") -> float:
    """``fps`` as a positive finite float [frames/s], else :class:`RenderError`."""
    if isinstance(fps, bool) or not isinstance(fps, int | float | np.integer | np.floating):
        raise RenderError(f"{name}: expected a positive number of frames per second, got {fps!r}")
    if not (math.isfinite(float(fps)) and fps > 0):
        raise RenderError(f"{name}: expected a positive number of frames per second, got {fps!r}")
    return float(fps)


def check_output_path(path: str | os.PathLike[str]) -> Path:
    """A writable video path ending in .mp4 or .gif, else :class:`RenderError` saying why.

    Checks the suffix, that the parent directory exists, that the path is not a directory,
    and that the file can be opened for writing (an empty probe file is removed again).
    """
    p = Path(path)
    if p.suffix.lower() not in VIDEO_SUFFIXES:
        raise RenderError(
            f"output path {str(p)!r}: expected a file ending in {' or '.join(VIDEO_SUFFIXES)}, "
            f"got suffix {p.suffix or '(none)'!r}"
        )
    if p.is_dir():
        raise RenderError(
            f"output path {str(p)!r} is a directory; give a file name such as episode.mp4"
        )
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        why = "is not a directory" if parent.exists() else "does not exist"
        raise RenderError(f"output path {str(p)!r}: the directory {str(parent)!r} {why}")
    existed = p.exists()
    try:
        with open(p, "ab"):
            pass
    except OSError as exc:
        raise RenderError(f"output path {str(p)!r} is not writable ({exc.strerror})") from None
    if not existed:
        p.unlink()
    return p


def _even(frame: np.ndarray) -> np.ndarray:
    """Pad a frame to even width and height (H.264 in yuv420p needs them) with the background."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    out = np.empty((h + h % 2, w + w % 2, 3), dtype=np.uint8)
    out[...] = np.asarray(BACKGROUND, dtype=np.uint8)
    out[:h, :w] = frame
    return out


class _VideoSink:
    """Streams frames to an mp4 (ffmpeg) or collects them for a gif (Pillow)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path = path
        self.fps = fps
        self.count = 0
        self._gif: list[np.ndarray] | None = None
        self._writer: Any = None
        if path.suffix.lower() == ".gif":
            self._gif = []
            return
        iio = _backend.load_imageio()
        try:
            self._writer = iio.get_writer(
                str(path),
                format="FFMPEG",
                mode="I",
                fps=fps,
                codec="libx264",
                quality=8,
                pixelformat="yuv420p",
                macro_block_size=1,  # no silent rescaling: _even pads instead
                ffmpeg_log_level="error",
            )
        except (ImportError, RuntimeError) as exc:
            raise MissingDependencyError(
                f"writing mp4 needs imageio-ffmpeg ({exc}); install it with: pip install 'formation_env[render]'"
            ) from None

    def add(self, frame: np.ndarray) -> None:
        self.count += 1
        if self._gif is not None:
            self._gif.append(frame)
        else:
            self._writer.append_data(_even(frame))

    def close(self) -> None:
        if self._gif is not None:
            iio = _backend.load_imageio()
            # Pillow stores gif frame durations in whole centiseconds; loop=0 repeats forever
            iio.mimwrite(
                str(self.path), self._gif, format="GIF", duration=1000.0 / self.fps, loop=0
            )
        elif self._writer is not None:
            self._writer.close()


def write_video(
    frames: Iterable[np.ndarray] | np.ndarray, path: str | os.PathLike[str], fps: float = 20.0
) -> Path:
    """Write frames (T, H, W, 3) uint8 to ``path`` (.mp4 or .gif) at ``fps``; returns the path."""
    p = check_output_path(path)
    sink = _VideoSink(p, check_fps(fps))
    try:
        for f in frames:
            sink.add(np.asarray(f, dtype=np.uint8))
    finally:
        sink.close()
    return p


def make_policy(policy: Any, env: Any, seed: int | None = None) -> Policy:
    """Resolve a policy spec to a function obs dict -> action dict for ``env``'s live agents.

    Accepted: a batched shared policy (an object with ``bind(core)`` whose call maps
    observations (M, obs_dim) to actions (M, action_dim), like ``formation_env.agents.make_policy(...)``,
    including SB3 models); any other callable obs dict -> action dict; ``"pure"`` (zero
    actions: the pure law); ``"random"`` (uniform in the Box, seeded by ``seed``).
    """
    _check_policy_spec(policy)
    par = _parallel(env)
    dim = par.core.action_dim
    if hasattr(policy, "bind"):
        bound = policy.bind(par.core) or policy

        def act(obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
            names = list(obs)
            if not names:
                return {}
            batch = np.asarray(
                bound(np.stack([np.asarray(obs[a]) for a in names])), dtype=np.float32
            )
            return {a: batch[k] for k, a in enumerate(names)}

        return act
    if callable(policy):
        return policy
    if policy == "pure":
        zero = np.zeros(dim, dtype=np.float32)
        return lambda obs: {a: zero for a in obs}
    rng = np.random.default_rng(seed)
    return lambda obs: {a: rng.uniform(-1.0, 1.0, dim).astype(np.float32) for a in obs}


def _check_policy_spec(policy: Any) -> None:
    """Reject what :func:`make_policy` cannot use, before any env is built."""
    if (
        callable(policy)
        or hasattr(policy, "bind")
        or (isinstance(policy, str) and policy in ("pure", "random"))
    ):
        return
    hint = ""
    if isinstance(policy, str | os.PathLike):
        hint = (
            "; for a saved stable-baselines3 model pass agents.make_policy(path), or use "
            "formation-env render --policy PATH"
        )
    raise RenderError(
        f"policy: expected a callable (obs dict -> action dict), a batched policy with bind(core), "
        f"'pure' or 'random', got {policy!r}{hint}"
    )


def record_episode(
    env: Any,
    policy: Any = "pure",
    path: str | os.PathLike[str] | None = None,
    *,
    fps: float | None = None,
    seed: int | None = None,
    max_steps: int | None = None,
    overlays: str | Iterable[str] | None = None,
    size: tuple[int, int] | None = None,
    trail_length: int = 60,
) -> np.ndarray | Recording:
    """Run one episode and record a frame after the reset and after every step.

    Args:
        env: a formation env (parallel, AEC, Gymnasium wrapper, any render mode) or a scenario
            (name, YAML path, dict or config; an env is then built for it).
        policy: callable obs dict -> action dict, ``"pure"``, ``"random"``, or a batched shared
            policy with ``bind(core)`` (e.g. ``formation_env.agents.make_policy("heuristic")`` or an SB3 zip).
        path: output file (.mp4 or .gif); ``None`` returns the frames instead.
        fps: frames per second of the video; default the scenario's ``render.fps``.
        seed: reset seed (and the random policy's seed).
        max_steps: stop after this many steps even if the episode goes on (default: its end).
        overlays, size, trail_length: as for :class:`~formation_env.render.Renderer`.

    Returns:
        frames (T, H, W, 3) uint8 with T = steps + 1 when ``path`` is None, else a
        :class:`Recording`. Frames come from a renderer of their own, so the env's own
        ``render_mode`` does not matter.
    """
    if fps is not None:
        fps = check_fps(fps)
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1
    ):
        raise RenderError(f"max_steps: expected a positive integer, got {max_steps!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
        raise RenderError(f"seed: expected an integer or None, got {seed!r}")
    out_path = None if path is None else check_output_path(path)
    check_overlays(overlays)
    _check_policy_spec(policy)
    if size is not None:
        from formation_env.render.camera import check_size

        size = check_size(size)

    if isinstance(env, str | os.PathLike | Mapping) or type(env).__name__ == "ScenarioConfig":
        import formation_env

        env = formation_env.parallel_env(env)
    par = _parallel(env)
    act = make_policy(policy, par, seed)
    renderer = Renderer(
        par.core, "rgb_array", size=size, overlays=overlays, trail_length=trail_length
    )
    fps = float(par.config.render.fps) if fps is None else fps
    sink = None if out_path is None else _VideoSink(out_path, fps)
    frames: list[np.ndarray] = []

    def emit() -> None:
        f = renderer.render(par.core_state, getattr(par, "_last", None))
        if sink is None:
            frames.append(f)
        else:
            sink.add(f)

    steps = 0
    try:
        obs, _ = par.reset(seed=seed)
        renderer.reset()
        emit()
        while par.agents and (max_steps is None or steps < max_steps):
            obs, _, _, _, _ = par.step(act(obs))
            steps += 1
            emit()
    finally:
        if sink is not None:
            sink.close()
        renderer.close()
    if sink is None:
        return np.stack(frames)
    state = par.core_state
    return Recording(
        out_path,
        sink.count,
        renderer.camera.size,
        fps,
        steps,
        float(state.episode_return[0]),
        bool(state.success[0]),
    )
