"""numba kernels of the env's bookkeeping for large teams (see :mod:`formation_env._jit`).

:func:`observe_nbr_kernel` is ``_kernels.observe_kernel`` with the nearest neighbours given
(``formation_env.law.neighbours.nearest``, O(N log N) per row on a grid) instead of found by
sorting every other robot per robot (O(N²) per row). Same blocks, same order, same values;
the numpy reference is ``FormationCore._observe_numpy``.
"""

from __future__ import annotations

import numpy as np

from formation_env._jit import chunk, kernel, prange
from formation_env.envs._kernels import _obs_own, _obs_rest


def _observe_nbr(
    pos, goal, slots, shift, vel, heading, ferr, nbr, lidar, nrays, h, curv, mu_min, spectrum, clip, out, nchunk
):
    nb, n = pos.shape[0], pos.shape[1]
    k = nbr.shape[2]
    dim = out.shape[2]
    for ch in prange(nchunk):
        r0, r1 = chunk(ch, nchunk, nb)
        row = np.empty(dim)
        for b in range(r0, r1):
            for i in range(n):
                _obs_own(b, i, pos, goal, slots, shift, vel, heading, ferr, row)
                col = 10
                for a in range(k):
                    j = nbr[b, i, a]
                    row[col + 2 * a] = pos[b, j, 0] - pos[b, i, 0]
                    row[col + 2 * a + 1] = pos[b, j, 1] - pos[b, i, 1]
                col += 2 * k
                _obs_rest(b, i, col, lidar, nrays, h, curv, mu_min, spectrum, clip, row, out)


observe_nbr_kernel = kernel(_observe_nbr)
