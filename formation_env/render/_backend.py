"""Lazy pygame loading and display detection.

pygame is imported only when a frame is first drawn (CONVENTIONS: optional packages load
lazily), and ``rgb_array`` rendering never initialises pygame's display: frames are drawn
on plain offscreen ``Surface`` objects, which need no video driver.
"""

from __future__ import annotations

import os
import sys
import warnings
from types import ModuleType
from typing import Any

from formation_env.render.errors import MissingDependencyError

__all__ = [
    "HeadlessDisplayWarning",
    "display_problem",
    "load_imageio",
    "load_pygame",
    "open_window",
]

_HEADLESS_DRIVERS = ("dummy", "offscreen")

#: whether this process set ``SDL_VIDEODRIVER`` itself (no display on Linux), as opposed to the user
_DRIVER_SET_HERE = False
_WARNED = False


class HeadlessDisplayWarning(UserWarning):
    """``render_mode="human"`` found no display: no window opens, rendering goes on offscreen."""


def _no_display_on_linux() -> bool:
    return sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


def load_pygame() -> ModuleType:
    """Import pygame (pygame-ce) for offscreen drawing, or raise :class:`MissingDependencyError`."""
    global _DRIVER_SET_HERE
    if "pygame" not in sys.modules:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        if _no_display_on_linux() and "SDL_VIDEODRIVER" not in os.environ:
            # no display can exist here, so pinning SDL to its dummy driver costs nothing and keeps
            # any later display initialisation (ours or a caller's) from failing on a missing X server
            os.environ["SDL_VIDEODRIVER"] = "dummy"
            _DRIVER_SET_HERE = True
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
    """Why no window can be shown here, or ``None`` if one probably can (or the user chose none).

    An ``SDL_VIDEODRIVER=dummy``/``offscreen`` that the user set is their choice, honoured
    without comment: the window opens on that driver, nothing is shown.
    """
    driver = os.environ.get("SDL_VIDEODRIVER", "").lower()
    if driver in _HEADLESS_DRIVERS and not _DRIVER_SET_HERE:
        return None
    if _no_display_on_linux():
        return "no display is available (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    return None


def _warn_once(message: str) -> None:
    global _WARNED
    if _WARNED:
        return
    _WARNED = True
    warnings.warn(message, HeadlessDisplayWarning, stacklevel=4)


def open_window(pygame: ModuleType, size: tuple[int, int], title: str) -> Any:
    """Open the ``human`` window; where none can be shown, warn once and go on offscreen.

    As Gymnasium's own environments do on a machine without a display, ``human`` mode keeps
    working: frames are drawn as usual and :meth:`~formation_env.render.Renderer.render`
    returns ``None``. The first time in a process it warns (:class:`HeadlessDisplayWarning`)
    why no window opens and what to use instead. Returns the window surface, or ``None``.
    """
    hint = (
        "; rendering goes on offscreen. For frames use render_mode='rgb_array', for video "
        "formation_env.render.record_episode (or set SDL_VIDEODRIVER=dummy to choose "
        "headless human mode without this warning)"
    )
    problem = display_problem()
    if problem is not None:
        _warn_once(f"render_mode='human': no window opens, because {problem}{hint}")
    try:
        pygame.display.init()
        window = pygame.display.set_mode(size)
    except pygame.error as exc:
        _warn_once(
            f"render_mode='human': no window opens, because pygame could not open one ({exc}){hint}"
        )
        return None
    pygame.display.set_caption(title)
    return window
