"""Vehicle kinematics (DESIGN §4 step 7).

Holonomic robots take any planar velocity. Non-holonomic ones (unicycle, differential
drive, car-like) move only along their heading at the start of the step — the
no-slip rows −sin θ ẋ + cos θ ẏ = 0 enter the velocity projection — and turn, with a
bounded rate, toward the direction that the formation constraints alone would allow:

* unicycle: |v| ≤ v_max, |ω| ≤ ω_max;
* differential drive: wheel speeds v ± ω b/2 within ±w_max (b the track width), so the
  forward speed limit is w_max − |ω| b/2;
* car-like: ω = v tan δ / L with |δ| ≤ δ_max, i.e. |ω| ≤ |v| tan δ_max / L, with v the
  speed applied in the same step (the pair never turns tighter than the minimum radius).

Heterogeneous teams are one :class:`VehicleSpec` with a kind per robot.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from formation_env.errors import ShapeError
from formation_env.law._checks import as_float_array
from formation_env.law.constraints import NoSlipConstraint

__all__ = [
    "CAR",
    "DIFF_DRIVE",
    "HOLONOMIC",
    "KIND_NAMES",
    "UNICYCLE",
    "VehicleSpec",
    "speed_limits",
    "turn_rate",
]

HOLONOMIC, UNICYCLE, DIFF_DRIVE, CAR = 0, 1, 2, 3
KIND_NAMES = {"holonomic": HOLONOMIC, "unicycle": UNICYCLE, "diff_drive": DIFF_DRIVE, "car": CAR}


@dataclass(frozen=True)
class VehicleSpec:
    """Per-robot vehicle kinds and limits, all arrays of shape (N,).

    ``kind`` holds :data:`HOLONOMIC`, :data:`UNICYCLE`, :data:`DIFF_DRIVE` or :data:`CAR`.
    Limits that do not apply to a robot's kind are ignored. Each limit is a scalar or (N,).
    """

    kind: np.ndarray
    v_max: np.ndarray
    omega_max: np.ndarray
    wheel_speed_max: np.ndarray
    track_width: np.ndarray
    steer_max: np.ndarray
    wheelbase: np.ndarray

    def __post_init__(self) -> None:
        kind = np.asarray(self.kind)
        if kind.ndim != 1 or not np.issubdtype(kind.dtype, np.integer):
            raise ShapeError(
                f"VehicleSpec.kind: expected an integer array (N,), got {kind.dtype} {kind.shape}"
            )
        bad = ~np.isin(kind, list(KIND_NAMES.values()))
        if np.any(bad):
            raise ShapeError(
                f"VehicleSpec.kind: unknown kind {int(kind[bad][0])} for robot {int(np.argmax(bad))}"
            )
        object.__setattr__(self, "kind", kind.astype(np.int64))
        n = kind.shape[0]
        for name in (
            "v_max",
            "omega_max",
            "wheel_speed_max",
            "track_width",
            "steer_max",
            "wheelbase",
        ):
            raw = as_float_array(f"VehicleSpec.{name}", getattr(self, name), finite=False)
            if raw.shape not in ((), (n,)):
                raise ShapeError(
                    f"VehicleSpec.{name}: expected a scalar or shape ({n},) (one per robot), got {raw.shape}"
                )
            arr = np.broadcast_to(raw, (n,))
            if np.any(np.isnan(arr)) or np.any(arr <= 0):
                i = int(np.argmax(np.isnan(arr) | (arr <= 0)))
                raise ShapeError(
                    f"VehicleSpec.{name}: robot {i} has {arr[i]!r}; every limit must be positive (inf allowed)"
                )
            object.__setattr__(self, name, arr.copy())
        ok = self.steer_max < np.pi / 2
        if np.any((kind == CAR) & ~ok):
            raise ShapeError("VehicleSpec.steer_max: must be below pi/2 for car-like robots")

    @staticmethod
    def uniform(
        num_robots: int,
        kind: int = HOLONOMIC,
        *,
        v_max: float = np.inf,
        omega_max: float = np.inf,
        wheel_speed_max: float = np.inf,
        track_width: float = 0.2,
        steer_max: float = 0.6,
        wheelbase: float = 0.3,
    ) -> VehicleSpec:
        """All robots of one kind with the same limits."""
        full = lambda v: np.full(num_robots, v, dtype=np.float64)  # noqa: E731
        return VehicleSpec(
            np.full(num_robots, kind, dtype=np.int64),
            full(v_max),
            full(omega_max),
            full(wheel_speed_max),
            full(track_width),
            full(steer_max),
            full(wheelbase),
        )

    @property
    def num_robots(self) -> int:
        return int(self.kind.shape[0])

    @functools.cached_property
    def nonholonomic(self) -> np.ndarray:
        """(N,) bool: robots with a no-slip constraint (read-only, computed once: the spec is frozen)."""
        mask = self.kind != HOLONOMIC
        mask.setflags(write=False)
        return mask

    @functools.cached_property
    def _kind_masks(self) -> dict[int, np.ndarray | None]:
        return {}

    def _kind_mask(self, kind: int) -> np.ndarray | None:
        """(N,) bool of the robots of ``kind``, or ``None`` when there are none (computed once)."""
        if kind not in self._kind_masks:
            mask = self.kind == kind
            mask.setflags(write=False)
            self._kind_masks[kind] = mask if np.any(mask) else None
        return self._kind_masks[kind]

    @functools.cached_property
    def turn_curvature_max(self) -> np.ndarray:
        """(N,) largest |ω|/|v| of each robot: tan δ_max / L for cars (1 / minimum turning
        radius), inf for the others."""
        out = np.where(self.kind == CAR, np.tan(np.minimum(self.steer_max, 1.5707)) / self.wheelbase, np.inf)
        out.setflags(write=False)
        return out

    @functools.cached_property
    def has_car(self) -> bool:
        return bool(np.any(self.kind == CAR))

    @functools.cached_property
    def has_diff_drive(self) -> bool:
        return bool(np.any(self.kind == DIFF_DRIVE))

    @functools.cached_property
    def _no_slip(self) -> tuple[NoSlipConstraint, ...]:
        return tuple(NoSlipConstraint(int(i)) for i in np.flatnonzero(self.nonholonomic))

    def no_slip_constraints(self) -> tuple[NoSlipConstraint, ...]:
        return self._no_slip


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def turn_rate(
    heading: np.ndarray,
    direction: np.ndarray,
    spec: VehicleSpec,
    dt: float,
    *,
    car_speed: np.ndarray | None = None,
    eps: float = 1e-9,
) -> np.ndarray:
    """ω (B, N) that turns each non-holonomic robot toward ``direction`` (B, N, 2) within one step ``dt``.

    The robot aims its heading along ``direction`` or against it (driving backwards), whichever
    is the smaller turn, and turns as far as its rate bound allows: it lands exactly on the
    direction when the turn fits in one step. Bounds: unicycle ω_max; differential drive also
    2 w_max / b (turning on the spot); car-like |v| tan δ_max / L with v = ``car_speed`` (B, N),
    the speed the car applies in this step (the law finds the pair (v, ω) that respects it, see
    ``step._stage``), or ω_max alone when ``car_speed`` is None. Holonomic robots (and robots
    asked not to move) get ω = 0.
    """
    speed = np.linalg.norm(direction, axis=-1)
    target = np.arctan2(direction[..., 1], direction[..., 0])
    err = _wrap(target - heading)
    err = np.where(
        np.abs(err) > np.pi / 2, _wrap(err + np.pi), err
    )  # reversing is the smaller turn
    err = np.where(speed > eps, err, 0.0)
    cap = spec.omega_max  # (N,): broadcasts against (B, N)
    dd = spec._kind_mask(DIFF_DRIVE)
    if dd is not None:
        cap = np.where(dd, np.minimum(cap, 2.0 * spec.wheel_speed_max / spec.track_width), cap)
    car = spec._kind_mask(CAR)
    if car is not None and car_speed is not None:
        cap = np.where(car, np.minimum(cap, car_speed * spec.turn_curvature_max), cap)
    omega = np.clip(err / dt, -cap, cap)
    return np.where(spec.nonholonomic, omega, 0.0)


def speed_limits(omega: np.ndarray, spec: VehicleSpec) -> np.ndarray:
    """Per-robot speed limit (B, N), or (N,) when it does not depend on ω: v_max, and for
    differential drive w_max − |ω| b/2 (≥ 0)."""
    if not spec.has_diff_drive:
        return spec.v_max  # (N,): broadcasts against (B, N)
    dd = spec.kind == DIFF_DRIVE
    lim = np.broadcast_to(spec.v_max, omega.shape).copy()
    if np.any(dd):
        wheel = np.maximum(spec.wheel_speed_max - 0.5 * np.abs(omega) * spec.track_width, 0.0)
        lim = np.where(dd, np.minimum(lim, wheel), lim)
    return lim
