"""Input validation shared by the law layer: clear errors that name the argument."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from formation_env.errors import NonFiniteError, ShapeError

Dim = int | None


def as_float_array(
    name: str, value: object, shape: Sequence[Dim] | None = None, *, finite: bool = True
) -> np.ndarray:
    """Return ``value`` as a float64 array, checking its shape (``None`` = any size) and finiteness."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(
            f"{name}: expected a float array, got {type(value).__name__} ({exc})"
        ) from None
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            want is None or got == want for got, want in zip(arr.shape, shape)
        )
        if not ok:
            want_s = "(" + ", ".join("*" if d is None else str(d) for d in shape) + ")"
            raise ShapeError(f"{name}: expected shape {want_s}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        first = tuple(int(i) for i in bad[0]) if bad.size else ()
        raise NonFiniteError(
            f"{name}: holds {len(bad)} non-finite value(s) (NaN or inf), first at index {first}"
        )
    return arr


def check_positive(name: str, arr: np.ndarray, *, strict: bool = True) -> None:
    """Raise if any entry of ``arr`` is not > 0 (or >= 0 when ``strict`` is False)."""
    bad = arr <= 0 if strict else arr < 0
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        rel = "positive" if strict else "non-negative"
        raise ShapeError(f"{name}: every entry must be {rel}, got {arr[idx]!r} at index {idx}")


def check_indices(name: str, idx: np.ndarray, num_robots: int) -> None:
    """Raise if robot indices fall outside ``[0, num_robots)``."""
    if idx.size and (idx.min() < 0 or idx.max() >= num_robots):
        raise ShapeError(
            f"{name}: robot indices must lie in [0, {num_robots}), got {idx.ravel().tolist()}"
        )
