"""Poses of the world's obstacles: the motion model of kinematic shapes.

Obstacles translate only (``Static``, ``ConstantVelocity``, ``WaypointPath`` of
:mod:`formation_env.world.shapes`), and a pose is a pure function of each batch row's time
``t``: nothing is integrated, so every query places the moving shapes from ``t`` afresh.
:class:`ObstacleMotion` turns a world's elements into batched translations per element
(distance-field term) and per convex part.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from formation_env.world.shapes import Element

__all__ = ["ObstacleMotion"]


class ObstacleMotion:
    """Translations of the moving elements of a world, batched over rows.

    Args:
        elements: the world's distance-field elements (each with its ``motion``).
        element_parts: (E, K) the convex parts of each element, padded with −1.
        num_parts: P, the number of convex parts.
    """

    def __init__(
        self, elements: Sequence[Element], element_parts: np.ndarray, num_parts: int
    ) -> None:
        self.num_elements = len(elements)
        self.num_parts = int(num_parts)
        self.element_parts = element_parts
        movers = [e for e, el in enumerate(elements) if el.motion.moving]
        #: (M,) indices of the moving elements, ascending
        self.movers = np.asarray(movers, dtype=np.intp)
        self._trajectories = [elements[e].motion.trajectory(elements[e].anchor) for e in movers]
        self._velocities = [
            elements[e].motion.velocity_trajectory(elements[e].anchor) for e in movers
        ]
        self._mover_parts = [element_parts[e][element_parts[e] >= 0] for e in movers]

    @property
    def moving(self) -> bool:
        """Some element moves."""
        return len(self.movers) > 0

    def element_displacement(self, t: np.ndarray) -> np.ndarray:
        """(B, E, 2) translation of every element at times ``t`` (B,) [s] (0 if static)."""
        out = np.zeros((t.shape[0], self.num_elements, 2))
        for k, e in enumerate(self.movers):
            out[:, e] = self._trajectories[k](t)
        return out

    def part_displacement(self, t: np.ndarray) -> np.ndarray | None:
        """(B, P, 2) translation of every convex part at ``t`` (B,), or ``None`` when nothing moves."""
        if not self.moving:
            return None
        out = np.zeros((t.shape[0], self.num_parts, 2))
        for k, parts in enumerate(self._mover_parts):
            out[:, parts] = self._trajectories[k](t)[:, None, :]
        return out

    def element_velocity(self, t: np.ndarray) -> np.ndarray | None:
        """(B, E, 2) velocity [length/s] of every element at times ``t`` (B,) [s], the analytic
        time derivative of :meth:`element_displacement` (right-sided at a path's corners; 0 for
        static elements), or ``None`` when nothing moves."""
        if not self.moving:
            return None
        out = np.zeros((t.shape[0], self.num_elements, 2))
        for k, e in enumerate(self.movers):
            out[:, e] = self._velocities[k](t)
        return out
