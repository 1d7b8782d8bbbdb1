"""Exceptions raised by formation_env.

Every error is a :class:`ValueError` subclass, so callers that only know the
Gymnasium/PettingZoo convention (``ValueError`` for bad input) still catch it,
and each message names the argument (or config path, agent, obstacle) and the
problem.
"""

from __future__ import annotations


class FormationError(ValueError):
    """Base class of every error this package raises for bad input or bad state."""


class ShapeError(FormationError):
    """An array argument has the wrong shape or dtype."""


class NonFiniteError(FormationError):
    """An array argument holds NaN or infinite values."""


class InfeasibleConstraintsError(FormationError):
    """A set of holonomic constraints has no solution near the given configuration."""


class GeometryError(FormationError):
    """An obstacle or robot geometry is invalid (degenerate polygon, robot inside an obstacle, ...)."""


class ConfigError(FormationError):
    """A scenario configuration is invalid; the message names the dotted path."""


class SeedError(FormationError):
    """A seed is neither ``None`` nor a non-negative integer; the message names the argument."""


class ActionError(FormationError):
    """An action dict or array passed to ``step`` is invalid; the message names the agent."""


class EpisodeFinishedError(FormationError):
    """``step`` was called on an episode that has ended, without ``reset``."""
