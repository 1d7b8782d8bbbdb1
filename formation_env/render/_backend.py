"""Lazy pygame loading and display detection.

pygame is imported only when a frame is first drawn (CONVENTIONS: optional packages load
lazily), and ``rgb_array`` rendering never initialises pygame's display: frames are drawn
on plain offscreen ``Surface`` objects, which need no video driver.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType
from typing import Any

from formation_env.render.errors import DisplayUnavailableError, MissingDependencyError

__all__ = ["HEADLESS_HUMAN_ENV", "display_problem", "load_imageio", "load_pygame", "open_window"]

#: Set to ``1`` to let ``render_mode="human"`` run on SDL's dummy video driver (tests, CI):
#: the whole window code path runs, nothing is shown.
HEADLESS_HUMAN_ENV = "FORMATION_ENV_HEADLESS_HUMAN"

_HEADLESS_DRIVERS = ("dummy", "offscreen")


def _no_display_on_linux() -> bool:
    return sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


def load_pygame() -> ModuleType:
    """Import pygame (pygame-ce) for offscreen drawing, or raise :class:`MissingDependencyError`."""
    if "pygame" not in sys.modules:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        if _no_display_on_linux():
            # no display can exist here, so pinning SDL to its dummy driver costs nothing and keeps
            # any later display initialisation (ours or a caller's) from failing on a missing X server
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    try:
        import pygame
    except ImportError as exc:
        raise MissingDependencyError(
            f"rendering needs pygame-ce, which is not installed ({exc}); "
            "install it with: pip install 'formation_env[render]'"
        ) from None
    if not pygame.font.get_init():
        pygame.font.init()
    return pygame


def load_imageio() -> Any:
    """Import ``imageio.v2`` (with imageio-ffmpeg for mp4), or raise :class:`MissingDependencyError`."""
    try:
        import imageio.v2 as iio
    except ImportError as exc:
        raise MissingDependencyError(
            f"writing video needs imageio and imageio-ffmpeg, which are not installed ({exc}); "
            "install them with: pip install 'formation_env[render]'"
        ) from None
    return iio


def display_problem() -> str | None:
    """Why no window can be opened here, or ``None`` if one probably can."""
    if os.environ.get(HEADLESS_HUMAN_ENV) == "1":
        return None
    if _no_display_on_linux():
        return "no display is available (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    driver = os.environ.get("SDL_VIDEODRIVER", "").lower()
    if driver in _HEADLESS_DRIVERS:
        return f"SDL_VIDEODRIVER={driver!r} is a headless video driver (no display)"
    return None


def open_window(pygame: ModuleType, size: tuple[int, int], title: str) -> Any:
    """Open the ``human`` window, or raise :class:`DisplayUnavailableError` saying why not."""
    hint = "; use render_mode='rgb_array' (frames as arrays) or formation_env.render.record_episode"
    problem = display_problem()
    if problem is not None:
        raise DisplayUnavailableError(f"render_mode='human' needs a display, but {problem}{hint}")
    try:
        pygame.display.init()
        window = pygame.display.set_mode(size)
    except pygame.error as exc:
        raise DisplayUnavailableError(
            f"render_mode='human' could not open a window ({exc}){hint}"
        ) from None
    pygame.display.set_caption(title)
    return window
