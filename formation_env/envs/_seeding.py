"""One check for every seed a front end accepts (PettingZoo, Gymnasium, the VecEnv).

numpy's ``default_rng`` takes any non-negative integer; everything else it rejects from
deep inside ``SeedSequence`` with a message that does not say which argument was wrong,
and it silently takes ``True`` as 1. :func:`check_seed` runs where the seed is given.
"""

from __future__ import annotations

import numpy as np

from formation_env.errors import SeedError

__all__ = ["check_seed"]


def check_seed(seed: object, name: str = "seed") -> int | None:
    """``seed`` as a Python ``int`` (numpy integers accepted) or ``None``.

    Raises:
        SeedError: (a ``ValueError``) naming ``name`` for a bool, a float, a string, any
            other type, or a negative integer.
    """
    if seed is None:
        return None
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer):
        raise SeedError(
            f"{name}: expected None or a non-negative integer, got {seed!r} of type "
            f"{type(seed).__name__}"
        )
    if seed < 0:
        raise SeedError(
            f"{name}: expected None or a non-negative integer, got {seed!r}, which is negative"
        )
    return int(seed)
