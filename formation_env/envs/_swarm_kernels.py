"""numba kernels of the env's bookkeeping for large teams (see :mod:`formation_env._jit`).

:func:`observe_nbr_kernel` is ``_kernels.observe_kernel`` with the nearest neighbours given
(``formation_env.law.neighbours.nearest``, O(N log N) per row on a grid) instead of found by
sorting every other robot per robot (O(N²) per row). Same blocks, same order, same values;
the numpy reference is ``FormationCore._observe_numpy``.
"""

from __future__ import annotations

import numpy as np

from formation_env._jit import kernel, prange
from formation_env.envs._kernels import _slog


def _observe_nbr(
    pos, goal, slots, shift, vel, heading, ferr, nbr, lidar, nrays, h, curv, mu_min, spectrum, clip, out
):
    nb, n = pos.shape[0], pos.shape[1]
    k = nbr.shape[2]
    dim = out.shape[2]
    for b in prange(nb):
        row = np.empty(dim)
        for i in range(n):
            row[0] = pos[b, i, 0] - (goal[b, 0] + slots[i, 0] + shift[b, i, 0])
            row[1] = pos[b, i, 1] - (goal[b, 1] + slots[i, 1] + shift[b, i, 1])
            row[2] = pos[b, i, 0] - goal[b, 0]
            row[3] = pos[b, i, 1] - goal[b, 1]
            row[4] = vel[b, i, 0]
            row[5] = vel[b, i, 1]
            row[6] = np.cos(heading[b, i])
            row[7] = np.sin(heading[b, i])
            row[8] = ferr[b, i, 0]
            row[9] = ferr[b, i, 1]
            col = 10
            for a in range(k):
                j = nbr[b, i, a]
                row[col + 2 * a] = pos[b, j, 0] - pos[b, i, 0]
                row[col + 2 * a + 1] = pos[b, j, 1] - pos[b, i, 1]
            col += 2 * k
            for r in range(nrays):
                row[col + r] = lidar[b, i, r]
            col += nrays
            if spectrum:
                row[col] = h[b, i, 0]
                row[col + 1] = h[b, i, 1]
                row[col + 2] = _slog(curv[b, i, 0])
                row[col + 3] = _slog(curv[b, i, 1])
                row[col + 4] = _slog(mu_min[b])
            for c in range(dim):
                out[b, i, c] = min(max(row[c], -clip), clip)


observe_nbr_kernel = kernel(_observe_nbr)
