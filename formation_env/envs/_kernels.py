"""numba kernels of the environment's per-step bookkeeping (see :mod:`formation_env._jit`).

:func:`reward_kernel` computes success and the six weighted reward terms of DESIGN §7 in one
pass per row, with the formulas of the numpy reference in
:meth:`formation_env.envs.core.FormationCore._rewards_numpy`.
"""

from __future__ import annotations

from formation_env._jit import kernel, prange


def _rewards(
    dist, pdist, prev, gmask, ferr, coll, hol_vel, actions, before,
    tol, ftol, has_form, w, shared, n_goal, terms, reward, success, first,
):
    nb, n = dist.shape
    na = actions.shape[2]
    for b in prange(nb):
        far = 0.0
        worst = 0.0
        for i in range(n):
            if gmask[i] and dist[b, i] > far:
                far = dist[b, i]
            if ferr[b, i] > worst:
                worst = ferr[b, i]
        ok = far < tol and (worst < ftol or not has_form)
        success[b] = ok
        first[b] = ok and not before[b]
        res = -w[3] * hol_vel[b]
        bonus = w[5] * (1.0 if first[b] else 0.0)
        for i in range(n):
            prog = prev[b, i] - pdist[b, i] if gmask[i] else 0.0
            en = 0.0
            for k in range(na):
                a = min(max(actions[b, i, k], -1.0), 1.0)
                en += a * a
            terms[0, b, i] = w[0] * prog
            terms[1, b, i] = -w[1] * ferr[b, i]
            terms[2, b, i] = -w[2] * coll[b, i]
            terms[3, b, i] = res
            terms[4, b, i] = -w[4] * en
            terms[5, b, i] = bonus
        if shared:
            for k in (0, 1, 2, 4):
                acc = 0.0
                for i in range(n):
                    acc += terms[k, b, i]
                acc = acc / n_goal if k == 0 else acc / n
                for i in range(n):
                    terms[k, b, i] = acc
        for i in range(n):
            r = 0.0
            for k in range(6):
                r += terms[k, b, i]
            reward[b, i] = r


reward_kernel = kernel(_rewards)
