"""Errors of the rendering layer (all :class:`~formation_env.errors.FormationError` subclasses)."""

from __future__ import annotations

from formation_env.errors import FormationError

__all__ = ["DisplayUnavailableError", "MissingDependencyError", "RenderError"]


class RenderError(FormationError):
    """A rendering or video argument is invalid (size, fps, overlay name, output path, policy)."""


class DisplayUnavailableError(RenderError):
    """``render_mode="human"`` was asked for where no display can be opened."""


class MissingDependencyError(RenderError, ImportError):
    """An optional package is not installed; the message names the pip extra that provides it.

    Also an :class:`ImportError`, so ``except ImportError`` around optional features keeps working.
    """
