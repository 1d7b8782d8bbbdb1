"""Analytic obstacle geometry for law tests (the law must not depend on pymunk)."""

from __future__ import annotations

import numpy as np

from formation_env.law import ObstacleGeometry


def circle_obstacles(centers: np.ndarray, radii: np.ndarray):
    """geometry_fn for static circular obstacles: every obstacle is listed for every robot."""
    centers = np.asarray(centers, dtype=float)
    radii = np.asarray(radii, dtype=float)

    def fn(pos: np.ndarray, t: np.ndarray) -> ObstacleGeometry:
        e = pos[:, :, None, :] - centers[None, None]
        dist_c = np.linalg.norm(e, axis=-1)
        u = e / dist_c[..., None]
        return ObstacleGeometry(dist_c - radii, u, dist_c, np.ones(dist_c.shape, dtype=bool))

    return fn
