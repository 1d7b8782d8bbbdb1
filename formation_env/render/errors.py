"""Errors of the rendering layer (all :class:`~formation_env.errors.FormationError` subclasses)."""

from __future__ import annotations

from formation_env.errors import FormationError

__all__ = ["DisplayUnavailableError", "MissingDependencyError", "RenderError"]


class RenderError(FormationError):
    """A rendering or video argument is invalid (size, fps, overlay name, output path, policy)."""


class DisplayUnavailableError(RenderError):
    """No display for ``render_mode="human"``. Kept for code that catches it: human mode now
    warns (:class:`~formation_env.render.HeadlessDisplayWarning`) and draws offscreen instead."""


class MissingDependencyError(RenderError, ImportError):
    """An optional package is not installed; the message names the pip extra that provides it.

    Also an :class:`ImportError`, so ``except ImportError`` around optional features keeps working.
    """
