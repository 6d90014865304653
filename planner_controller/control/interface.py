"""Acceleration commands u_a from the kinematic model: the ASR interface and the PD baseline.

Sources: Fainekos, Girard, Kress-Gazit & Pappas, "Temporal logic motion planning for dynamic robots",
Automatica 2009 (the interface and its bound); thesis sections 2.5, 5.2 and 6.2 (Table 1);
`shared/MATH.md`, sections "Interface of the approximate simulation relation" and "PD baseline".

Notation: z (m) and v (m/s) are the position and velocity of Sigma_k; r (m) and r_dot (m/s) the position
and velocity of the vehicle; e = r - z the tracking error. All vectors are world-frame 3-vectors.

Both laws clamp the norm of u_a to u_max, scaling the whole vector, so the commanded direction is kept
(clipping each axis would bend it, and the transformation T turns that direction into the tilt).

Default alpha = 0.185, the value the thesis's own numbers imply: at constant v the interface lags z by
2 alpha |v| / (k (1 + alpha)), and the thesis's steady error of about 0.15 m at its mission's leg speed of
0.48 m/s gives alpha = l / (2 |v| - l) = 0.185 (MATH.md). The experiments bear it out (E7 of
docs/results/report.md): with it the surveillance mission's steady error is 0.150 m, the ASR stays in its
cells on the comparison route up to 1.6 m/s (the thesis: 1.4), ahead of PD (1.2), and it is ahead of PD in
all 28 of E7's plant conditions, wind among them: its stiffer position gain k^2 (1 + alpha) / (4 alpha) =
1.6 k^2 holds off the drag that at alpha = 1 (0.5 k^2) pushes the vehicle out of its cells at any speed.
Without wind alpha = 1 stays in its cells at every speed E7 flies (z waits for the slow vehicle at each cell).
The price is the input bound k v_max (1 + 1/(2 alpha)) = 3.7 k v_max: within u_max = 4 m/s^2 only up to
v_max = 1.08 m/s at k = 1, and the paper's sufficient condition needs u_max of about 5 v_max (7.0 m/s^2 at
1.4 m/s). Above that the clamp can act and 2 v_max / k is not a theorem even on a double integrator; on the
quadrotor it is not one anyway (thesis section 5.2), and in E7 raising u_max from 4 to 7 m/s^2 changed no
highest safe speed. The damping ratio is sqrt(alpha / (1 + alpha)) = 0.40 (0.71 at alpha = 1).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner_controller.control.vector_field import Vec3

FloatArray = NDArray[np.float64]

DEFAULT_ALPHA = 0.185  # dimensionless, the thesis-implied value; see the module docstring
DEFAULT_K = 1.0  # 1/s, time scale of the interface (the thesis has k = 1)
DEFAULT_U_MAX = 4.0  # m/s^2, acceleration limit of MATH.md
# Relative margin on |u|^2 <= u_max^2 below which a float sum of squares decides "no clamp" alone: numpy's dot
# (BLAS, with fused multiply-adds) and the float sum differ by a few ulps, far less than this.
_CLAMP_MARGIN = 1e-9


class InterfaceError(ValueError):
    """Invalid parameters of an acceleration law or of a bound."""


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise InterfaceError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def clamp_norm(u: ArrayLike, u_max: float) -> FloatArray:
    """u scaled down to norm u_max if it is longer, keeping its direction (m/s^2)."""
    u = np.asarray(u, dtype=float)
    norm = math.sqrt(float(u @ u))
    if norm > u_max:
        return u * (u_max / norm)
    return u


def clamp_norm3(x: float, y: float, z: float, u_max: float) -> Vec3:
    """clamp_norm for one vector given as three floats, returned as three floats, bit for bit the same.

    Below the clamp (by _CLAMP_MARGIN) the vector is returned as it is, with no array; near or above it the
    norm is clamp_norm's own, so that the scaled vector has its rounding.
    """
    if x * x + y * y + z * z <= (1.0 - _CLAMP_MARGIN) * (u_max * u_max):
        return (x, y, z)
    u = clamp_norm((x, y, z), u_max)
    return (float(u[0]), float(u[1]), float(u[2]))


def tracking_bound(k: float, v_max: float) -> float:
    """|r - z| <= 2 v_max / k (m) for the double integrator started at rest with r(0) = z(0) (MATH.md)."""
    return 2.0 * _check_positive("v_max", v_max) / _check_positive("k", k)


def disturbed_tracking_bound(alpha: float, k: float, v_max: float, d_max: float) -> float:
    """|r - z| <= 2 v_max / k + 4 sqrt(alpha) d_max / k^2 (m) on r'' = u_a + d with |d| <= d_max (m/s^2).

    From W^2 = |e|^2 + alpha |e + 2 r_dot / k|^2: d enters e + 2 r_dot / k as (2/k) d, so
    d(W^2)/dt gains 2 alpha (2/k) (e + 2 r_dot / k).d <= (4 sqrt(alpha) / k) W d_max, and
    W' <= -(k/2) W + v_max + (2 sqrt(alpha) / k) d_max: W, hence |e|, stays below the ratio (MATH.md).
    """
    alpha = _check_positive("alpha", alpha)
    k = _check_positive("k", k)
    d_max = float(d_max)
    if not (math.isfinite(d_max) and d_max >= 0.0):
        raise InterfaceError(f"d_max must be a finite number >= 0, got {d_max!r}")
    return tracking_bound(k, v_max) + 4.0 * math.sqrt(alpha) * d_max / k**2


def input_bound(alpha: float, k: float, v_max: float) -> float:
    """k v_max (1 + 1/(2 alpha)): the largest |u_a| (m/s^2) of the interface while W <= 2 v_max / k.

    With |v| <= v_max. Tight: it is reached with v, e and e + 2 r_dot / k suitably aligned (MATH.md).
    """
    alpha = _check_positive("alpha", alpha)
    return _check_positive("k", k) * _check_positive("v_max", v_max) * (1.0 + 1.0 / (2.0 * alpha))


def sufficient_bound(alpha: float, k: float, v_max: float) -> float:
    """The paper's bound on |u_a| (m/s^2): k (v_max / 2) (1 + |1 - 1/alpha| + 2/sqrt(alpha)).

    Fainekos et al. 2009, by the triangle inequality; it is >= input_bound, with equality at alpha = 1.
    """
    alpha = _check_positive("alpha", alpha)
    k = _check_positive("k", k)
    v_max = _check_positive("v_max", v_max)
    return k * (v_max / 2.0) * (1.0 + abs(1.0 - 1.0 / alpha) + 2.0 / math.sqrt(alpha))


def simulation_function(e: ArrayLike, r_dot: ArrayLike, alpha: float, k: float) -> float:
    """W = sqrt(|e|^2 + alpha |e + 2 r_dot / k|^2) (m), with e = r - z (m) and r_dot (m/s).

    Along the double integrator driven by the interface, d(W^2)/dt = -k W^2 - 2 e.v, so
    W' <= -(k/2) W + v_max, and |e| <= W (Fainekos et al. 2009; MATH.md).
    """
    e = np.asarray(e, dtype=float)
    q = e + (2.0 / k) * np.asarray(r_dot, dtype=float)
    return math.sqrt(float(e @ e) + alpha * float(q @ q))


@dataclass(frozen=True)
class BoundReport:
    """The interface's input bounds against the acceleration limit, for a scenario's parameters."""

    alpha: float  # dimensionless
    k: float  # 1/s
    v_max: float  # m/s
    u_max: float  # m/s^2
    tight_bound: float  # m/s^2, input_bound(alpha, k, v_max)
    sufficient_bound: float  # m/s^2, sufficient_bound(alpha, k, v_max)
    tracking_bound: float  # m, 2 v_max / k

    @property
    def tight_holds(self) -> bool:
        """Whether the tight input bound is within u_max: then the clamp never acts and the theorem holds."""
        return self.tight_bound <= self.u_max

    @property
    def sufficient_holds(self) -> bool:
        """Whether the paper's sufficient condition holds."""
        return self.sufficient_bound <= self.u_max

    def summary(self) -> str:
        """One line for a run's summary."""
        return (
            f"ASR alpha={self.alpha:g} k={self.k:g} v_max={self.v_max:g} m/s: "
            f"|u_a| <= {self.tight_bound:.3f} (tight, {'ok' if self.tight_holds else 'EXCEEDS'}), "
            f"{self.sufficient_bound:.3f} (paper, {'ok' if self.sufficient_holds else 'EXCEEDS'}) "
            f"vs u_max={self.u_max:g} m/s^2; tracking bound {self.tracking_bound:.3f} m"
        )

    def as_dict(self) -> dict[str, float | bool]:
        """Plain values for metrics.json."""
        return {
            "alpha": self.alpha,
            "k": self.k,
            "v_max": self.v_max,
            "u_max": self.u_max,
            "tight_bound": self.tight_bound,
            "sufficient_bound": self.sufficient_bound,
            "tracking_bound": self.tracking_bound,
            "tight_holds": self.tight_holds,
            "sufficient_holds": self.sufficient_holds,
        }


def check_input_bound(alpha: float, k: float, v_max: float, u_max: float) -> BoundReport:
    """Both input bounds of the interface for (alpha, k, v_max), compared with u_max (m/s^2)."""
    return BoundReport(
        alpha=alpha,
        k=k,
        v_max=v_max,
        u_max=_check_positive("u_max", u_max),
        tight_bound=input_bound(alpha, k, v_max),
        sufficient_bound=sufficient_bound(alpha, k, v_max),
        tracking_bound=tracking_bound(k, v_max),
    )


class AccelerationLaw(ABC):
    """What the controller needs from the ASR interface or the PD baseline."""

    name: ClassVar[str]  # as written in scenarios and metrics
    u_max: float  # m/s^2

    def __init_subclass__(cls, **kwargs: object) -> None:
        """A fast `tick_command` holds for the formula it was written beside: a subclass that changes the
        formula (`raw_command` or `command`) without writing its own `tick_command` goes through command(),
        so an inherited fast form never flies the parent's formula in its place."""
        super().__init_subclass__(**kwargs)
        own = vars(cls)
        if ("raw_command" in own or "command" in own) and "tick_command" not in own:
            cls.tick_command = AccelerationLaw.tick_command  # type: ignore[method-assign]

    @abstractmethod
    def raw_command(self, v: ArrayLike, z: ArrayLike, r: ArrayLike, r_dot: ArrayLike) -> FloatArray:
        """u_a (m/s^2) before the clamp."""

    def command(self, v: ArrayLike, z: ArrayLike, r: ArrayLike, r_dot: ArrayLike) -> FloatArray:
        """u_a (m/s^2) with |u_a| <= u_max, direction kept."""
        return clamp_norm(self.raw_command(v, z, r, r_dot), self.u_max)

    def tick_command(self, v: Sequence[float], z: Sequence[float], r: Sequence[float],
                     r_dot: Sequence[float]) -> Vec3:
        """`command` for one tick, each vector three floats: what the 200 Hz loop calls.

        A law overrides it with float arithmetic that gives command()'s numbers bit for bit (no array per
        tick); this default goes through command().
        """
        u = self.command(v, z, r, r_dot)
        return (float(u[0]), float(u[1]), float(u[2]))


@dataclass(frozen=True)
class AsrInterface(AccelerationLaw):
    """The approximate-simulation interface: u_a = (k/2) v - k^2 ((1 + alpha)/(4 alpha)) (r - z) - k r_dot.

    Fainekos et al. 2009 with time scale k (k = 1 is the thesis's form, section 5.2). On r'' = u_a started at
    rest with r(0) = z(0), |r - z| <= 2 v_max / k; see check_input_bound for whether u_max allows it.
    """

    name: ClassVar[str] = "asr"
    alpha: float = DEFAULT_ALPHA  # dimensionless, > 0
    k: float = DEFAULT_K  # 1/s, > 0
    u_max: float = DEFAULT_U_MAX  # m/s^2
    position_gain: float = field(init=False)  # 1/s^2, k^2 (1 + alpha) / (4 alpha)

    def __post_init__(self) -> None:
        for name in ("alpha", "k", "u_max"):
            object.__setattr__(self, name, _check_positive(name, getattr(self, name)))
        object.__setattr__(self, "position_gain", self.k**2 * (1.0 + self.alpha) / (4.0 * self.alpha))

    def raw_command(self, v: ArrayLike, z: ArrayLike, r: ArrayLike, r_dot: ArrayLike) -> FloatArray:
        v, z, r, r_dot = (np.asarray(x, dtype=float) for x in (v, z, r, r_dot))
        return (0.5 * self.k) * v - self.position_gain * (r - z) - self.k * r_dot

    def tick_command(self, v: Sequence[float], z: Sequence[float], r: Sequence[float],
                     r_dot: Sequence[float]) -> Vec3:
        """raw_command's formula per axis in floats, then clamp_norm3: command()'s numbers, no array."""
        (vx, vy, vz), (zx, zy, zz), (rx, ry, rz), (wx, wy, wz) = v, z, r, r_dot
        k = self.k
        half_k, gain = 0.5 * k, self.position_gain
        return clamp_norm3(half_k * vx - gain * (rx - zx) - k * wx, half_k * vy - gain * (ry - zy) - k * wy,
                           half_k * vz - gain * (rz - zz) - k * wz, self.u_max)

    def tracking_bound(self, v_max: float) -> float:
        """2 v_max / k (m)."""
        return tracking_bound(self.k, v_max)

    def check(self, v_max: float) -> BoundReport:
        """The input bounds of this interface at v_max (m/s) against its u_max."""
        return check_input_bound(self.alpha, self.k, v_max, self.u_max)


@dataclass(frozen=True)
class PdController(AccelerationLaw):
    """The PD baseline: u_a = kp (z - r) + kd (v - r_dot) per axis; defaults are Table 1 (section 6.2).

    The thesis writes r''_des = kp e + kd e' with e the error of the vehicle from the abstract model; the
    signs here make a position error pull r toward z (MATH.md).
    """

    name: ClassVar[str] = "pd"
    kp_xy: float = 1.061  # 1/s^2
    kd_xy: float = 0.911  # 1/s
    kp_z: float = 0.966  # 1/s^2
    kd_z: float = 1.061  # 1/s
    u_max: float = DEFAULT_U_MAX  # m/s^2
    kp: FloatArray = field(init=False, repr=False, compare=False)  # 1/s^2, per axis
    kd: FloatArray = field(init=False, repr=False, compare=False)  # 1/s, per axis

    def __post_init__(self) -> None:
        for name in ("kp_xy", "kd_xy", "kp_z", "kd_z", "u_max"):
            object.__setattr__(self, name, _check_positive(name, getattr(self, name)))
        object.__setattr__(self, "kp", np.array([self.kp_xy, self.kp_xy, self.kp_z]))
        object.__setattr__(self, "kd", np.array([self.kd_xy, self.kd_xy, self.kd_z]))

    def raw_command(self, v: ArrayLike, z: ArrayLike, r: ArrayLike, r_dot: ArrayLike) -> FloatArray:
        v, z, r, r_dot = (np.asarray(x, dtype=float) for x in (v, z, r, r_dot))
        return self.kp * (z - r) + self.kd * (v - r_dot)

    def tick_command(self, v: Sequence[float], z: Sequence[float], r: Sequence[float],
                     r_dot: Sequence[float]) -> Vec3:
        """raw_command's formula per axis in floats, then clamp_norm3: command()'s numbers, no array."""
        (vx, vy, vz), (zx, zy, zz), (rx, ry, rz), (wx, wy, wz) = v, z, r, r_dot
        kp, kd, kp_z, kd_z = self.kp_xy, self.kd_xy, self.kp_z, self.kd_z
        return clamp_norm3(kp * (zx - rx) + kd * (vx - wx), kp * (zy - ry) + kd * (vy - wy),
                           kp_z * (zz - rz) + kd_z * (vz - wz), self.u_max)
