"""The FMU contract (DESIGN.md "FMU contract"): the names the plant binds, and the check of a name map.

Contract names, with the causality an FMU variable needs to serve each one:

- inputs ``ax_cmd``, ``ay_cmd``, ``az_cmd`` (required, m/s^2, world frame, ENU) and ``yaw_cmd`` (rad);
- outputs ``x``, ``y``, ``z`` (required, m), ``vx``, ``vy``, ``vz`` (required, m/s), ``phi``, ``theta``,
  ``psi`` (rad), ``p``, ``q``, ``r`` (rad/s), ``thrust`` (N);
- parameters ``x0``, ``y0``, ``z0`` (m), ``vx0``, ``vy0``, ``vz0`` (m/s), ``psi0`` (rad): the initial state.

A name map ``{contract name: FMU variable name}`` binds an FMU whose variables have other names; a contract
name the map leaves out is looked up by its own name. :func:`check_map` checks a map against an FMU's
variables before anything is instantiated: every key is a contract name, every mapped FMU name exists, the
binding is one-to-one, the causality fits (contract inputs onto FMU inputs, outputs onto outputs, initial
state onto parameters) and every bound variable is a scalar Real (FMI 3.0: Float64). Every other FMU parameter
is set by its own name (``[plant.parameters]``). This module is pure: it reads variable descriptions (any
object with ``name``, ``causality``, ``type``, ``valueReference`` and, for FMI 3.0, ``shape``) and imports
no fmpy.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

REQUIRED_INPUTS = ("ax_cmd", "ay_cmd", "az_cmd")
OPTIONAL_INPUTS = ("yaw_cmd",)
REQUIRED_OUTPUTS = ("x", "y", "z", "vx", "vy", "vz")
OPTIONAL_OUTPUTS = ("phi", "theta", "psi", "p", "q", "r", "thrust")
#: Parameters that carry the initial state, in the order of InitialState's fields.
INITIAL_STATE_PARAMETERS = ("x0", "y0", "z0", "vx0", "vy0", "vz0", "psi0")
POSITION_PARAMETERS = INITIAL_STATE_PARAMETERS[:3]
INPUTS = REQUIRED_INPUTS + OPTIONAL_INPUTS
OUTPUTS = REQUIRED_OUTPUTS + OPTIONAL_OUTPUTS
REQUIRED = REQUIRED_INPUTS + REQUIRED_OUTPUTS
#: Every name a map may have as a key, in the order the contract lists them.
CONTRACT_NAMES = INPUTS + OUTPUTS + INITIAL_STATE_PARAMETERS
CAUSALITY = {**dict.fromkeys(INPUTS, "input"), **dict.fromkeys(OUTPUTS, "output"),
             **dict.fromkeys(INITIAL_STATE_PARAMETERS, "parameter")}
UNITS = {"ax_cmd": "m/s2", "ay_cmd": "m/s2", "az_cmd": "m/s2", "yaw_cmd": "rad",
         "x": "m", "y": "m", "z": "m", "vx": "m/s", "vy": "m/s", "vz": "m/s",
         "phi": "rad", "theta": "rad", "psi": "rad", "p": "rad/s", "q": "rad/s", "r": "rad/s", "thrust": "N",
         "x0": "m", "y0": "m", "z0": "m", "vx0": "m/s", "vy0": "m/s", "vz0": "m/s", "psi0": "rad"}
REAL_TYPES = ("Real", "Float64")  # FMI 2.0, FMI 3.0


def describe_names() -> str:
    """The contract names by role, for help texts."""
    return (f"inputs {', '.join(REQUIRED_INPUTS)} (required), {', '.join(OPTIONAL_INPUTS)}; "
            f"outputs {', '.join(REQUIRED_OUTPUTS)} (required), {', '.join(OPTIONAL_OUTPUTS)}; "
            f"initial-state parameters {', '.join(INITIAL_STATE_PARAMETERS)}")


def frame_offset(bound: Iterable[str], requested: Sequence[float],
                 start: Sequence[float]) -> tuple[float, float, float]:
    """World minus FMU frame (m) for an FMU asked to start at `requested` that starts at `start` (DESIGN.md
    "FMU contract"): zero on every axis whose initial-position parameter (x0, y0, z0) is among the `bound`
    contract names, since the FMU was placed there; on the others `requested - start`, so a controller that
    adds the offset to the FMU's positions flies an FMU that cannot be placed in a frame shifted onto its
    start, and sees world coordinates."""
    bound = set(bound)
    x, y, z = (0.0 if name in bound else float(want) - float(own)
               for name, want, own in zip(POSITION_PARAMETERS, requested, start, strict=True))
    return (x, y, z)


def parse_map(items: Iterable[str]) -> dict[str, str]:
    """A name map from ``CONTRACT=FMU_NAME`` items (the command lines' --map); ValueError names a bad item.

    Whether the names fit an FMU is for :func:`check_map`; here only the form and a repeated key."""
    names: dict[str, str] = {}
    for item in items:
        contract, sep, fmu_name = item.partition("=")
        contract, fmu_name = contract.strip(), fmu_name.strip()
        if not sep or not contract or not fmu_name:
            raise ValueError(f"expected CONTRACT=FMU_NAME, found {item!r}")
        if contract in names:
            raise ValueError(f"{contract} is mapped twice, to {names[contract]} and to {fmu_name}")
        names[contract] = fmu_name
    return names


@dataclass(frozen=True)
class Binding:
    """Which FMU variable serves each contract name, by value reference, in contract order."""

    inputs: dict[str, int] = field(default_factory=dict)
    outputs: dict[str, int] = field(default_factory=dict)
    initial: dict[str, int] = field(default_factory=dict)  # initial-state parameters the FMU has
    names: dict[str, str] = field(default_factory=dict)  # contract name -> FMU variable name

    @property
    def variables(self) -> tuple[str, ...]:
        """The contract names that are bound."""
        return tuple(self.names)


class MapError(ValueError):
    """A name map that cannot bind this FMU; ``problems`` holds one phrase per failure."""

    def __init__(self, problems: Sequence[str]):
        self.problems = tuple(problems)
        super().__init__("; ".join(self.problems))


class Missing(ValueError):
    """Required contract names that no FMU variable serves (after the map)."""

    def __init__(self, missing: Sequence[str]):
        self.missing = tuple(missing)
        super().__init__(", ".join(self.missing))


def _role(name: str) -> str:
    return {"input": "a contract input needs an FMU input", "output": "a contract output needs an FMU output",
            "parameter": "an initial-state name needs an FMU parameter"}[CAUSALITY[name]]


def _unfit(contract: str, var: Any) -> str | None:
    """Why FMU variable `var` cannot serve `contract`, or None."""
    if var.causality != CAUSALITY[contract]:
        return f"wrong causality: {_role(contract)}, found {var.name} with causality {var.causality}"
    if var.type not in REAL_TYPES:
        return f"not Real: expected a Real (FMI 3.0: Float64), found {var.name} of type {var.type}"
    if tuple(getattr(var, "shape", ()) or ()) != ():
        return f"not a scalar: found {var.name} with dimensions {tuple(var.shape)}"
    return None


def check_map(variables: Iterable[Any], names: Mapping[str, str] | None = None) -> Binding:
    """Bind the contract to an FMU's variables through the map `names`; raise MapError or Missing.

    An explicitly mapped name must fit; a name left to its own spelling is bound where it fits and otherwise
    only counts as missing when it is required (an FMU may well have a local variable called ``r``).
    """
    names = dict(names or {})
    by_name = {v.name: v for v in variables}
    problems = [f"{key} = {value!r}: unknown contract name (expected one of {', '.join(CONTRACT_NAMES)})"
                for key, value in names.items() if key not in CAUSALITY]
    binding = Binding()
    groups = {"input": binding.inputs, "output": binding.outputs, "parameter": binding.initial}
    missing: list[str] = []
    bound_to: dict[str, str] = {}  # FMU variable name -> the first contract name bound to it
    for contract in CONTRACT_NAMES:
        mapped = contract in names
        fmu_name = names.get(contract, contract)
        label = f"{contract} = {fmu_name!r}" if mapped else f"{contract} (by its own name)"
        var = by_name.get(fmu_name)
        if var is None:
            if contract in REQUIRED:
                missing.append(f"{contract} (mapped to {fmu_name})" if mapped else contract)
            elif mapped:
                problems.append(f"{label}: unknown name: the FMU has no variable {fmu_name}")
            continue
        why = _unfit(contract, var)
        if why is not None:
            if mapped or contract in REQUIRED:
                problems.append(f"{label}: {why}")
            continue
        if fmu_name in bound_to:
            problems.append(f"{label}: not one-to-one: {bound_to[fmu_name]} is bound to {fmu_name} too")
            continue
        bound_to[fmu_name] = contract
        groups[CAUSALITY[contract]][contract] = var.valueReference
        binding.names[contract] = fmu_name
    if problems:
        raise MapError(problems)
    if missing:
        raise Missing(missing)
    return binding
