"""The abstract kinematic model Sigma_k: z' = v with |v| <= v_max.

Sources: thesis section 5.1, equation 10 (A_k = 0, B_k = C_k = I, D_k = 0); `shared/MATH.md`, section
"Abstract kinematic model".

The controller holds v constant over a tick (it is the field's value at the start of the tick), and for a
constant v the explicit Euler step z + v*dt is the exact solution of z' = v, not an approximation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner_controller.control.vector_field import Route, Vec3

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Relative slack on |v| <= v_max for floating-point rounding (the hover field reaches v_max at vertices).
_SPEED_RTOL = 1e-9


class KinematicError(ValueError):
    """Base of the errors raised by this module."""


class SpeedLimitError(KinematicError):
    """A velocity above the model's v_max: a bug upstream, since every field keeps |v| <= v_max."""


def step(z: ArrayLike, v: ArrayLike, dt: float) -> FloatArray:
    """Position (m) after dt (s) at constant velocity v (m/s): z + v*dt, exact for Sigma_k."""
    if not (math.isfinite(dt) and dt > 0.0):
        raise KinematicError(f"dt must be a finite number > 0, got {dt!r}")
    return np.asarray(z, dtype=float) + np.asarray(v, dtype=float) * dt


@dataclass(frozen=True)
class KinematicModel:
    """Sigma_k with its speed bound. A velocity above v_max is rejected, not clamped.

    Every field of `vector_field` keeps |v| <= v_max, so a larger v means a bug upstream; clamping would
    hide it, and the tracking bound 2 v_max / k of the interface assumes |v| <= v_max.
    """

    v_max: float  # m/s

    def __post_init__(self) -> None:
        if not (math.isfinite(self.v_max) and self.v_max > 0.0):
            raise KinematicError(f"v_max must be a finite number > 0, got {self.v_max!r}")

    def step(self, z: ArrayLike, v: ArrayLike, dt: float) -> FloatArray:
        """Position (m) after dt (s) at velocity v (m/s); raises SpeedLimitError if |v| > v_max."""
        v = np.asarray(v, dtype=float)
        self._check_speed(math.sqrt(float(v @ v)))
        return step(z, v, dt)

    def tick_step(self, z: Sequence[float], v: Sequence[float], dt: float) -> Vec3:
        """`step` for one tick, each vector three floats, and dt (s) already checked: z + v dt, no array."""
        (zx, zy, zz), (vx, vy, vz) = z, v
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if not speed <= self.v_max * (1.0 + _SPEED_RTOL):  # _check_speed's test, without its call every tick
            self._check_speed(speed)
        return (zx + vx * dt, zy + vy * dt, zz + vz * dt)

    def _check_speed(self, speed: float) -> None:
        if not speed <= self.v_max * (1.0 + _SPEED_RTOL):
            raise SpeedLimitError(f"|v| = {speed:.9g} m/s exceeds v_max = {self.v_max:.9g} m/s")


@dataclass(frozen=True)
class KinematicPath:
    """A trajectory of Sigma_k sampled every dt: the abstract path z(t) of the thesis's figures."""

    t: FloatArray  # s, (n + 1,), t[n] = n * dt
    z: FloatArray  # m, (n + 1, 3)
    v: FloatArray  # m/s, (n, 3), velocity held over [t[n], t[n + 1])
    index: IntArray  # route progress index used over [t[n], t[n + 1]), (n,)

    def cells(self, h: float) -> list[tuple[int, int, int]]:
        """The distinct cells z passed through, in order (consecutive repeats merged)."""
        indices = np.floor(self.z / h).astype(np.int64)
        visited: list[tuple[int, int, int]] = []
        for i, j, k in indices.tolist():
            if not visited or visited[-1] != (i, j, k):
                visited.append((i, j, k))
        return visited


def fly(route: Route, z0: ArrayLike, dt: float, n_steps: int) -> KinematicPath:
    """Fly Sigma_k along `route` from z0 (m) for n_steps ticks of dt (s), as the controller does while the
    vehicle keeps up (without a vehicle there is nothing to wait for: controller.py, "Waiting for the vehicle").

    Each tick: index = route.advance(z, index); v = route.field(z, index); z = z + v*dt.
    """
    if n_steps < 0:
        raise KinematicError(f"n_steps must be >= 0, got {n_steps}")
    model = KinematicModel(route.v_max)
    z = np.empty((n_steps + 1, 3))
    v = np.empty((n_steps, 3))
    index = np.empty(n_steps, dtype=np.int64)
    z[0] = np.asarray(z0, dtype=float)
    progress = 0
    for n in range(n_steps):
        progress = route.advance(z[n], progress)
        index[n] = progress
        v[n] = route.field(z[n], progress)
        z[n + 1] = model.step(z[n], v[n], dt)
    return KinematicPath(t=np.arange(n_steps + 1) * dt, z=z, v=v, index=index)
