"""Acceleration laws as plugins: the registry of the laws a scenario's ``[controller] kind`` can name.

A law is one class: a subclass of `Law` (an `interface.AccelerationLaw`), added with `@register`. The class
declares, in one place, all that the rest of the tool knows of it:

- its parameters: the fields of its frozen dataclass, with their defaults and units (`Law.parameters`), and
  the range each may take as a ``[controller]`` key (`Law.ranges`);
- how it is built from the numbers of a ``[controller]`` table (`Law.build`);
- `tracking_bound(v_max)`: the bound on |r - z| it guarantees (m), or None;
- its metrics: what it adds to metrics.json under "interface" (`Law.metrics`);
- its tuning search space, which `tune` searches (`Law.search_space`).

No other module tests a law's kind: they ask the registry (`law_class`), and a study that compares named laws
(the thesis's ASR against PD) names them to the registry. The math of the two laws of the thesis stays in
`interface.py`; the classes here add what a plugin declares. A ``[controller]`` table may carry the keys of
every registered law (a sweep over ``controller.kind`` flies each law with its own), so two laws that share a
key (u_max) must give it the same default and range (`register` checks).

A law may keep state from one tick to the next within a flight (a feed-forward term's last reference
velocity, say): whoever flies builds a fresh law for each flight (`ControllerSpec.law`, `tune.Problem.law`).

Tuning boxes. PD tunes kp and kd for x and y (shared) and for z. The box keeps the outer loop a time-scale
below the attitude loop (MATH.md: natural frequency 39.9 rad/s): sqrt(kp) <= 39.9 / 5 gives kp <= 64 1/s^2,
and kd <= 2 * 8 = 16 1/s (damping ratio <= 1 at that frequency); the usual cascade rule is an inner loop 3 to
10 times faster. ASR tunes alpha (on a log scale) and the time scale k, under the tight input bound of
MATH.md, k v_max (1 + 1/(2 alpha)) <= u_max (`interface.input_bound`): on the ramp, k is searched as a
fraction of the largest k the bound allows at the bound speed, so every candidate satisfies it; on a route,
k is searched directly and the bisection's speeds are capped where the bound would break (`speed_limit`).
"""

from __future__ import annotations

import dataclasses
import math
from abc import abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from planner_controller.control.interface import (
    AccelerationLaw,
    AsrInterface,
    BoundReport,
    PdController,
    disturbed_tracking_bound,
    input_bound,
)
from protocol.messages import ACC_CAP

BOUND_RTOL = 1e-12  # k and v are kept this much inside the input bound, so rounding cannot cross it


class LawError(ValueError):
    """A law that cannot be registered, or a kind that names no registered law (one line)."""


@dataclass(frozen=True)
class Range:
    """The values a number of a scenario may take: [lo, hi], or (lo, hi] when lo_open."""

    noun: str  # what the number is, for messages ("a speed")
    lo: float  # in `unit`
    hi: float  # in `unit`
    unit: str = ""  # "" for a dimensionless number
    lo_open: bool = False

    def expected(self) -> str:
        def show(x: float) -> str:
            return str(int(x)) if x == int(x) and abs(x) < 1e15 else f"{x:g}"

        unit = f" {self.unit}" if self.unit else ""
        return f"{self.noun} in {'(' if self.lo_open else '['}{show(self.lo)}, {show(self.hi)}]{unit}"

    def bounds(self) -> dict[str, Any]:
        """Keyword arguments of the scenario reader's number()."""
        return {"lo": self.lo, "hi": self.hi, "lo_open": self.lo_open, "what": self.expected()}


U_MAX_RANGE = Range("an acceleration", 0.01, ACC_CAP, "m/s^2")


@dataclass(frozen=True)
class SearchSpace:
    """The box `tune` searches for a law, and how a point of it maps to the law's parameters.

    This base maps each coordinate to the parameter of its name; a law whose box has other coordinates
    (a log scale, a fraction of a bound) subclasses it.
    """

    names: tuple[str, ...]  # the box's coordinates
    bounds: tuple[tuple[float, float], ...]  # (lo, hi) of each coordinate, in its unit

    @property
    def keys(self) -> tuple[str, ...]:
        """The parameters a point sets (the others keep the scenario's values)."""
        return self.names

    def gains(self, x: Sequence[float]) -> dict[str, float]:
        """The parameters of point x."""
        return {name: float(value) for name, value in zip(self.names, x, strict=True)}

    def point(self, gains: Mapping[str, float]) -> list[float]:
        """The point of the parameters `gains` (not clipped into the box)."""
        return [float(gains[name]) for name in self.names]

    def constraint(self) -> str | None:
        """The input bound every point of the box keeps, as a sentence for the report; None if none."""
        return None


class Law(AccelerationLaw):
    """A registered acceleration law: a frozen dataclass whose init fields are its parameters."""

    ranges: ClassVar[Mapping[str, Range]]  # each parameter's range as a [controller] key

    @classmethod
    def parameters(cls) -> dict[str, float]:
        """The parameters and their defaults, in the order of the dataclass."""
        return {f.name: f.default for f in dataclasses.fields(cls) if f.init}

    @classmethod
    def build(cls, params: Mapping[str, float], dt: float | None = None) -> Law:
        """The law with the parameters of `params` that are its own (the defaults for the others); dt (s) is
        the control tick, for a law that needs it."""
        return cls(**{name: params[name] for name in cls.parameters() if name in params})

    @classmethod
    @abstractmethod
    def search_space(cls, objective: str, u_max: float, bound_speed: float) -> SearchSpace:
        """The tuning box for `objective` ("ramp" or "route"), with the acceleration limit u_max (m/s^2) and
        the speed (m/s) at which an input bound must hold on the ramp."""

    def values(self) -> dict[str, float]:
        """This law's parameters, by name."""
        return {name: getattr(self, name) for name in self.parameters()}

    def tracking_bound(self, v_max: float) -> float | None:
        """The bound (m) on |r - z| this law guarantees at v_max (m/s); None when it has none."""
        return None

    def disturbed_tracking_bound(self, v_max: float, d_max: float) -> float | None:
        """The bound (m) on |r - z| under a disturbance of norm <= d_max (m/s^2); None when it has none."""
        return None

    def input_check(self, v_max: float) -> BoundReport | None:
        """This law's input bounds at v_max (m/s) against its u_max; None when it has none."""
        return None

    def speed_limit(self) -> float:
        """The largest v_max (m/s) at which this law's input bound holds (inf: no bound)."""
        return math.inf

    def steady_lag(self, speed: float) -> float | None:
        """The predicted |r - z| (m) on a straight leg at constant speed (m/s) on r'' = u_a; None if unknown."""
        return None

    def metrics(self, v_max: float) -> dict[str, Any]:
        """What metrics.json says of this law under "interface": its parameters, then its input bounds."""
        check = self.input_check(v_max)
        return {**self.values(), **(check.as_dict() if check is not None else {})}


_LAWS: dict[str, type[Law]] = {}


def register(cls: type[Law]) -> type[Law]:
    """Add a law class to the registry under its `name` (a class decorator); raises LawError."""
    name = getattr(cls, "name", "")
    if not (isinstance(name, str) and name.isidentifier()):
        raise LawError(f"{cls.__qualname__}: name: expected an identifier, found {name!r}")
    if name in _LAWS and _LAWS[name] is not cls:
        raise LawError(f"{cls.__qualname__}: name {name!r} is taken by {_LAWS[name].__qualname__}")
    params = cls.parameters()
    for key, default in params.items():
        if isinstance(default, bool) or not isinstance(default, int | float):
            raise LawError(f"{cls.__qualname__}: {key}: expected a number as its default, found {default!r}")
    if set(cls.ranges) != set(params):
        raise LawError(f"{cls.__qualname__}: ranges: expected one per parameter ({', '.join(params)}), "
                       f"found {', '.join(cls.ranges)}")
    shared_defaults, shared_ranges = table_defaults(), table_ranges()
    for key, default in params.items():
        if key in shared_defaults and (shared_defaults[key], shared_ranges[key]) != (default, cls.ranges[key]):
            raise LawError(f"{cls.__qualname__}: {key}: expected the default {shared_defaults[key]!r} and range "
                           f"{shared_ranges[key].expected()} another law gives it, found {default!r} and "
                           f"{cls.ranges[key].expected()}")
    _LAWS[name] = cls
    return cls


def kinds() -> tuple[str, ...]:
    """The names of the registered laws, in the order they were registered."""
    return tuple(_LAWS)


def law_class(kind: str) -> type[Law]:
    """The registered law of that name; raises LawError listing the registered kinds."""
    try:
        return _LAWS[kind]
    except (KeyError, TypeError):
        raise LawError(f"controller kind must be one of {', '.join(kinds())}, got {kind!r}") from None


def table_ranges() -> dict[str, Range]:
    """The range of every number of a [controller] table, in the order the laws' `ranges` give them."""
    return {key: value for cls in _LAWS.values() for key, value in cls.ranges.items()}


def table_defaults() -> dict[str, float]:
    """Every registered law's parameters with their defaults: the numbers of a [controller] table."""
    defaults = {key: value for cls in _LAWS.values() for key, value in cls.parameters().items()}
    return {key: defaults[key] for key in table_ranges()}


# ---- the laws of the thesis --------------------------------------------------------------------------------

ASR_LOG_ALPHA = (math.log10(0.05), math.log10(20.0))  # log10 of alpha (dimensionless)
ASR_K_FRACTION = (0.02, 1.0)  # ramp: k as a fraction of the largest k the input bound allows
ASR_K = (0.1, 10.0)  # 1/s, route: k itself
PD_KP = (0.1, 64.0)  # 1/s^2
PD_KD = (0.1, 16.0)  # 1/s


def asr_k_limit(alpha: float, v_max: float, u_max: float) -> float:
    """The largest time scale k (1/s) with k v_max (1 + 1/(2 alpha)) <= u_max (MATH.md), less BOUND_RTOL."""
    return u_max / input_bound(alpha, 1.0, v_max) * (1.0 - BOUND_RTOL)


def asr_speed_limit(alpha: float, k: float, u_max: float) -> float:
    """The largest v_max (m/s) with k v_max (1 + 1/(2 alpha)) <= u_max (MATH.md), less BOUND_RTOL."""
    return u_max / input_bound(alpha, k, 1.0) * (1.0 - BOUND_RTOL)


@dataclass(frozen=True, kw_only=True)
class AsrSearch(SearchSpace):
    """The ASR's box: log10(alpha), and k (route) or k as a fraction of its input-bound limit (ramp)."""

    ramp: bool  # the ramp objective (k as a fraction of asr_k_limit at bound_speed)
    u_max: float  # m/s^2
    bound_speed: float  # m/s, where the input bound must hold on the ramp

    @property
    def keys(self) -> tuple[str, ...]:
        return ("alpha", "k")

    def k_limit(self, alpha: float) -> float:
        """Ramp objective: the largest k (1/s) the input bound allows at bound_speed."""
        return asr_k_limit(alpha, self.bound_speed, self.u_max)

    def gains(self, x: Sequence[float]) -> dict[str, float]:
        alpha = float(10.0 ** x[0])
        k = float(x[1]) * self.k_limit(alpha) if self.ramp else float(x[1])
        return {"alpha": alpha, "k": k}

    def point(self, gains: Mapping[str, float]) -> list[float]:
        alpha, k = gains["alpha"], gains["k"]
        return [math.log10(alpha), k / self.k_limit(alpha) if self.ramp else k]

    def constraint(self) -> str:
        return f"k v_max (1 + 1/(2 alpha)) <= u_max = {self.u_max:g} m/s² (MATH.md)"


@register
class AsrLaw(AsrInterface, Law):
    """The approximate-simulation interface (`interface.AsrInterface`: its math, parameters and defaults)."""

    ranges: ClassVar[Mapping[str, Range]] = {
        "u_max": U_MAX_RANGE,
        "alpha": Range("a number", 1e-3, 1e3),
        "k": Range("a time scale", 0.01, 100.0, "1/s"),
    }

    @classmethod
    def search_space(cls, objective: str, u_max: float, bound_speed: float) -> SearchSpace:
        ramp = objective == "ramp"
        return AsrSearch(names=("log10_alpha", "k_fraction" if ramp else "k"),
                         bounds=(ASR_LOG_ALPHA, ASR_K_FRACTION if ramp else ASR_K), ramp=ramp, u_max=u_max,
                         bound_speed=bound_speed)

    def disturbed_tracking_bound(self, v_max: float, d_max: float) -> float:
        return disturbed_tracking_bound(self.alpha, self.k, v_max, d_max)

    def input_check(self, v_max: float) -> BoundReport:
        return self.check(v_max)

    def speed_limit(self) -> float:
        return asr_speed_limit(self.alpha, self.k, self.u_max)

    def steady_lag(self, speed: float) -> float:
        """2 alpha |v| / (k (1 + alpha)): u_a = 0 with r' = v gives (k/2) v - k^2 (1 + alpha)/(4 alpha) e -
        k v = 0 (MATH.md "Interface of the approximate simulation relation")."""
        return 2.0 * self.alpha * speed / (self.k * (1.0 + self.alpha))


@register
class PdLaw(PdController, Law):
    """The PD baseline (`interface.PdController`: its math, and Table 1 as its defaults)."""

    ranges: ClassVar[Mapping[str, Range]] = {
        "u_max": U_MAX_RANGE,
        "kp_xy": Range("a gain", 1e-3, 1e4, "1/s^2"),
        "kd_xy": Range("a gain", 1e-3, 1e3, "1/s"),
        "kp_z": Range("a gain", 1e-3, 1e4, "1/s^2"),
        "kd_z": Range("a gain", 1e-3, 1e3, "1/s"),
    }

    @classmethod
    def search_space(cls, objective: str, u_max: float, bound_speed: float) -> SearchSpace:
        return SearchSpace(names=("kp_xy", "kd_xy", "kp_z", "kd_z"), bounds=(PD_KP, PD_KD, PD_KP, PD_KD))


DEFAULT_KIND = AsrLaw.name  # a [controller] table without a kind
THESIS_LAWS = (AsrLaw.name, PdLaw.name)  # the interface and its PD baseline, which the thesis's experiments compare
PD_TABLE_1 = {key: value for key, value in PdLaw.parameters().items() if key != "u_max"}  # thesis Table 1
