"""The diagonal blocks J_GG of the field's Hessian, one per constrained group (the local scheme).

The local scheme (DESIGN §4, "Local scheme") needs of J only its diagonal blocks: the block of
group G is the Hessian of φ in the coordinates of G's robots with every other robot held
still. :class:`GroupLayout` fixes where each block lives in one flat array per batch row, so
field terms can add into it (``FieldTerm.evaluate_blocks`` / ``accumulate_blocks``) and the
law can read it, without ever forming the 2N × 2N matrix: a swarm of N free robots holds 4N
numbers per row instead of 4N².

Layout: groups are numbered by :func:`formation_env.law.constraint_groups` (connected
components of robots joined by any constraint; a free robot is a group of one). Group g with
s_g robots has a block of d_g = 2 s_g coordinates, stored row-major at
``blocks[:, offset[g] : offset[g] + d_g²]``, its robots in ascending order (robot i is the
``local[i]``-th of its group, coordinates 2 local[i] and 2 local[i] + 1).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

__all__ = ["GroupLayout"]


@dataclass(frozen=True, eq=False)
class GroupLayout:
    """Where the group blocks of J live in a flat (B, H) array (see the module docstring).

    * ``group`` (N,): each robot's group; ``local`` (N,): its index within the group.
    * ``size`` (G,), ``dim`` (G,) = 2·size, ``offset`` (G,): the block of group g is
      ``blocks[:, offset[g] : offset[g] + dim[g]**2]``, row-major; ``total`` = H.
    * ``members`` (N,): robots listed group by group, ascending within a group, group g at
      ``members[start[g] : start[g + 1]]``.
    """

    group: np.ndarray
    local: np.ndarray = field(init=False)
    size: np.ndarray = field(init=False)
    dim: np.ndarray = field(init=False)
    offset: np.ndarray = field(init=False)
    members: np.ndarray = field(init=False)
    start: np.ndarray = field(init=False)
    total: int = field(init=False)

    def __post_init__(self) -> None:
        g = np.asarray(self.group, dtype=np.int64)
        ng = int(g.max()) + 1 if g.size else 0
        size = np.bincount(g, minlength=ng).astype(np.int64)
        members = np.argsort(g, kind="stable").astype(np.int64)
        start = np.concatenate([[0], np.cumsum(size)]).astype(np.int64)
        local = np.empty_like(g)
        local[members] = np.arange(g.size) - start[g[members]]
        dim = 2 * size
        offset = np.concatenate([[0], np.cumsum(dim * dim)[:-1]]).astype(np.int64) if ng else np.zeros(0, np.int64)
        for name, value in (
            ("group", g), ("local", local), ("size", size), ("dim", dim), ("offset", offset),
            ("members", members), ("start", start),
        ):  # fmt: skip
            value = np.ascontiguousarray(value)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "total", int((dim * dim).sum()))

    @property
    def num_robots(self) -> int:
        return int(self.group.shape[0])

    @property
    def num_groups(self) -> int:
        return int(self.size.shape[0])

    @property
    def singletons(self) -> bool:
        """Every robot is a group of its own (a free swarm: H = 4N)."""
        return self.num_groups == self.num_robots

    def group_robots(self, g: int) -> np.ndarray:
        """The robots of group ``g``, ascending."""
        return self.members[self.start[g] : self.start[g + 1]]

    # ------------------------------------------------------------------ flat indices
    def entry(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Flat indices (..., 2, 2) of the 2×2 block of robots (p, q) (same group) in a row."""
        p = np.asarray(p, dtype=np.int64)
        q = np.asarray(q, dtype=np.int64)
        g = self.group[p]
        d = self.dim[g][..., None, None]
        a = np.arange(2)
        rows = 2 * self.local[p][..., None, None] + a[:, None]
        cols = 2 * self.local[q][..., None, None] + a[None, :]
        return self.offset[g][..., None, None] + rows * d + cols

    @functools.cached_property
    def robot_entries(self) -> np.ndarray:
        """(N, 2, 2) flat indices of each robot's own block J_ii."""
        r = np.arange(self.num_robots)
        out = self.entry(r, r)
        out.setflags(write=False)
        return out

    @functools.cached_property
    def coords(self) -> tuple[np.ndarray, np.ndarray]:
        """(H,) row and column coordinate (of X, 0 … 2N − 1) of every flat entry."""
        rows = np.empty(self.total, dtype=np.int64)
        cols = np.empty(self.total, dtype=np.int64)
        for g in range(self.num_groups):
            c = np.stack([2 * self.group_robots(g), 2 * self.group_robots(g) + 1], 1).reshape(-1)
            d = c.size
            sl = slice(int(self.offset[g]), int(self.offset[g]) + d * d)
            rows[sl] = np.repeat(c, d)
            cols[sl] = np.tile(c, d)
        rows.setflags(write=False)
        cols.setflags(write=False)
        return rows, cols

    def from_dense(self, hess: np.ndarray) -> np.ndarray:
        """The group blocks (B, H) of a dense Hessian (B, 2N, 2N): the definition of J_GG."""
        rows, cols = self.coords
        return hess[:, rows, cols]

    def to_dense(self, blocks: np.ndarray) -> np.ndarray:
        """The block-diagonal matrix (B, 2N, 2N) of the group blocks (for tests and small teams)."""
        b = blocks.shape[0]
        n = 2 * self.num_robots
        out = np.zeros((b, n, n))
        rows, cols = self.coords
        out[:, rows, cols] = blocks
        return out

    def group_block(self, blocks: np.ndarray, g: int) -> np.ndarray:
        """The block (B, d, d) of group ``g``."""
        d = int(self.dim[g])
        o = int(self.offset[g])
        return blocks[:, o : o + d * d].reshape(-1, d, d)

    # ------------------------------------------------------------------ adding terms (numpy)
    def add_robot_blocks(self, blocks: np.ndarray, k: np.ndarray) -> None:
        """blocks += the per-robot 2×2 blocks k (B, N, 2, 2) on the diagonal."""
        blocks[:, self.robot_entries] += k

    def add_pair_blocks(self, blocks: np.ndarray, i: np.ndarray, j: np.ndarray, k: np.ndarray) -> None:
        """blocks += the Hessian of Σ_e ψ_e(x_j − x_i) given the per-edge Hessians k (B, E, 2, 2):
        +k on the diagonal blocks of i and j, −k on the blocks (i, j), (j, i) where i and j share
        a group (the other off-diagonal blocks are not stored)."""
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        if i.size == 0:
            return
        np.add.at(blocks, (slice(None), self.robot_entries[i]), k)
        np.add.at(blocks, (slice(None), self.robot_entries[j]), k)
        same = self.group[i] == self.group[j]
        if np.any(same):
            ks = k[:, same]
            np.add.at(blocks, (slice(None), self.entry(i[same], j[same])), -ks)
            np.add.at(blocks, (slice(None), self.entry(j[same], i[same])), -ks.transpose(0, 1, 3, 2))

    @functools.cached_property
    def _kernel_args(self) -> tuple[np.ndarray, ...]:
        rbase = np.ascontiguousarray(self.robot_entries[:, 0, 0])
        rdim = np.ascontiguousarray(self.dim[self.group])
        for a in (rbase, rdim):
            a.setflags(write=False)
        return rbase, rdim, self.group, self.local, self.offset, self.dim

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """(robot block start, robot block stride, group, local, offset, dim), as the block
        kernels take them: robot i's own block starts at ``rbase[i]`` with row stride ``rdim[i]``."""
        return self._kernel_args
