"""`python -m plant_fmu inspect FMU`: a user's first look at an FMU before writing a name map.

It prints the FMU's FMI version and kind, every variable with its causality, type, unit and start value, and
proposes a ``[plant.variables]`` block for the contract names it can match (DESIGN.md "FMU contract"), naming
those it cannot.

How a contract name is matched (:func:`propose`). Only FMU variables of the causality the contract name needs
(input, output, parameter) that are scalar Reals are candidates. A candidate of the same name wins outright.
Otherwise each variable is read for a *quantity* and an *axis*:

- the quantity from its unit (m: position, m/s: velocity, m/s2: acceleration, rad: angle, rad/s: angular rate,
  N: force) and from the words of its name (``pos``, ``position``; ``vel``, ``velocity``, ``speed``; ``acc``,
  ``accel``, ``acceleration``, ``u``; ``roll``, ``pitch``, ``yaw``, ``heading``; ``rate``, ``omega``;
  ``thrust``, ``force``). Unit and words that disagree give no quantity;
- the axis from a word ``x``/``y``/``z`` or ``1``/``2``/``3``, or from a short form such as ``vx``, ``ax``,
  ``px``; angles and rates from ``roll``/``phi``, ``pitch``/``theta``, ``yaw``/``psi``/``heading``, or about
  x, y, z;
- an initial-state parameter also needs a word ``start``, ``init``, ``initial`` or ``ic``, or a name ending
  in ``0``.

A candidate whose quantity and axis equal the contract name's matches (one more point when its unit is the
contract's unit too). A contract name is proposed only when exactly one candidate has the best score, and each
FMU variable serves one contract name at most, so the block is one-to-one; a tie is reported as ambiguous.
Names are split into words at every non-alphanumeric character, at lower-to-upper case changes and where
digits follow letters (``accX`` -> ``acc``, ``x``; ``pos1`` -> ``pos``, ``1``). The heuristic only
proposes: the map is checked like any other when the plant loads the FMU.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from plant_fmu.contract import (
    CAUSALITY,
    CONTRACT_NAMES,
    INITIAL_STATE_PARAMETERS,
    POSITION_PARAMETERS,
    REAL_TYPES,
    REQUIRED,
    UNITS,
    MapError,
    Missing,
    check_map,
)

# contract name -> (quantity, axis)
CONTRACT_FEATURES = {
    **{f"a{a}_cmd": ("acceleration", a) for a in "xyz"},
    "yaw_cmd": ("angle", "yaw"),
    **{a: ("position", a) for a in "xyz"},
    **{f"v{a}": ("velocity", a) for a in "xyz"},
    "phi": ("angle", "roll"), "theta": ("angle", "pitch"), "psi": ("angle", "yaw"),
    "p": ("rate", "roll"), "q": ("rate", "pitch"), "r": ("rate", "yaw"),
    "thrust": ("force", ""),
    **{f"{a}0": ("position", a) for a in "xyz"},
    **{f"v{a}0": ("velocity", a) for a in "xyz"},
    "psi0": ("angle", "yaw"),
}
UNIT_QUANTITY = {"m": "position", "m/s": "velocity", "m/s2": "acceleration", "m/s^2": "acceleration",
                 "rad": "angle", "rad/s": "rate", "N": "force"}
WORD_QUANTITY = {
    **dict.fromkeys(("pos", "position"), "position"),
    **dict.fromkeys(("vel", "velocity", "speed"), "velocity"),
    **dict.fromkeys(("acc", "accel", "acceleration", "u"), "acceleration"),
    **dict.fromkeys(("roll", "pitch", "yaw", "heading", "phi", "theta", "psi"), "angle"),
    **dict.fromkeys(("rate", "omega"), "rate"),
    **dict.fromkeys(("thrust", "force"), "force"),
}
WORD_AXIS = {"x": "x", "y": "y", "z": "z", "1": "x", "2": "y", "3": "z",
             "roll": "roll", "phi": "roll", "pitch": "pitch", "theta": "pitch",
             "yaw": "yaw", "psi": "yaw", "heading": "yaw"}
SHORT_FORM = re.compile(r"^(?P<q>v|a|u|p|r|w)(?P<axis>[xyz])$")  # vx, ax, ux, px, rx, wx
SHORT_QUANTITY = {"v": "velocity", "a": "acceleration", "u": "acceleration", "p": "position", "r": "position",
                  "w": "rate"}
INITIAL_WORDS = {"start", "init", "initial", "ic"}
ROTATION_AXIS = {"x": "roll", "y": "pitch", "z": "yaw"}  # an angle or rate about x, y, z


def words(name: str) -> list[str]:
    """The words of a variable name, lower case: split at non-alphanumerics, lower-to-upper changes and where
    digits follow letters."""
    spaced = re.sub(r"([a-zA-Z])([0-9])", r"\1 \2", re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", name))
    return [w.lower() for w in re.split(r"[^A-Za-z0-9]+", spaced) if w]


@dataclass(frozen=True)
class Reading:
    """What a variable's name and unit say it is."""

    quantity: str | None  # "position", "velocity", ... or None
    axis: str | None  # "x", "y", "z", "roll", "pitch", "yaw", "" (no axis) or None
    initial: bool  # the name marks an initial value


def read(name: str, unit: str | None) -> Reading:
    ws = words(name)
    by_words = {WORD_QUANTITY[w] for w in ws if w in WORD_QUANTITY}
    axes = [WORD_AXIS[w] for w in ws if w in WORD_AXIS]
    for w in ws:
        match = SHORT_FORM.match(w)
        if match:
            by_words.add(SHORT_QUANTITY[match["q"]])
            axes.append(match["axis"])
    by_unit = UNIT_QUANTITY.get(unit or "")
    if by_unit is not None and by_words - {by_unit}:
        quantity = None  # unit and words disagree
    elif by_unit is not None:
        quantity = by_unit
    else:
        quantity = next(iter(by_words)) if len(by_words) == 1 else None
    if quantity in ("angle", "rate"):
        axes = [ROTATION_AXIS.get(a, a) for a in axes]
    axis = axes[-1] if len(set(axes)) == 1 else ("" if not axes else None)
    initial = bool(INITIAL_WORDS & set(ws)) or name.endswith("0")
    return Reading(quantity, axis, initial)


def unit_of(var: Any) -> str | None:
    """A variable's unit, its own or its declared type's (Modelica tools put it on the type)."""
    return getattr(var, "unit", None) or getattr(getattr(var, "declaredType", None), "unit", None)


def _score(contract: str, var: Any) -> int:
    """How well FMU variable `var` fits contract name `contract`: 0 not at all, 100 the same name."""
    if var.causality != CAUSALITY[contract] or var.type not in REAL_TYPES or tuple(getattr(var, "shape", ())):
        return 0
    if var.name == contract:
        return 100
    quantity, axis = CONTRACT_FEATURES[contract]
    seen = read(var.name, unit_of(var))
    if seen.quantity != quantity or seen.axis != axis:
        return 0
    if contract in INITIAL_STATE_PARAMETERS and not seen.initial:
        return 0
    return 10 + (unit_of(var) == UNITS[contract])


@dataclass(frozen=True)
class Proposal:
    """A proposed name map, and the contract names it leaves out."""

    names: dict[str, str]  # contract name -> FMU variable name, one-to-one
    ambiguous: dict[str, tuple[str, ...]]  # contract name -> the equally good candidates
    unmatched: tuple[str, ...]  # contract names with no candidate


def propose(variables: Iterable[Any]) -> Proposal:
    """The best unique candidate for each contract name, in contract order (module docstring)."""
    variables = [v for v in variables if not v.name.startswith("der(")]
    names: dict[str, str] = {}
    ambiguous: dict[str, tuple[str, ...]] = {}
    unmatched: list[str] = []
    used: set[str] = set()
    for contract in CONTRACT_NAMES:
        scored = [(_score(contract, v), v.name) for v in variables if v.name not in used]
        best = max((s for s, _ in scored), default=0)
        top = tuple(name for s, name in scored if s == best and s > 0)
        if len(top) == 1:
            names[contract] = top[0]
            used.add(top[0])
        elif top:
            ambiguous[contract] = top
        else:
            unmatched.append(contract)
    return Proposal(names, ambiguous, tuple(unmatched))


def _cell(value: Any) -> str:
    return "-" if value is None or value == "" else str(value)


def report(path: Path, md: Any, kind: str) -> str:
    """The text `inspect` prints."""
    variables = md.modelVariables
    lines = [f"{path}: {kind} (fmiVersion {md.fmiVersion}), model {md.modelName}",
             f"variables ({len(variables)}):"]
    rows = [("name", "causality", "type", "unit", "start", "description")]
    rows += [(v.name, v.causality, v.type, _cell(unit_of(v)), _cell(v.start), _cell(v.description))
             for v in variables]
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines += ["  " + "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=False)) + "  " + row[5]
              for row in rows]
    proposal = propose(variables)
    lines += ["", "proposed name map (paste into the scenario; names bound by their own spelling need no line):",
              "[plant.variables]"]
    lines += [f'{contract} = "{name}"' for contract, name in proposal.names.items() if name != contract]
    own = [c for c, name in proposal.names.items() if name == c]
    if own:
        lines.append(f"# bound by their own names: {', '.join(own)}")
    for contract, candidates in proposal.ambiguous.items():
        lines.append(f"# {contract}: ambiguous between {', '.join(candidates)}")
    lines += _unmatched_lines(proposal.unmatched)
    lines.append(_verdict(variables, proposal.names))
    return "\n".join(lines)


def _unmatched_lines(unmatched: Sequence[str]) -> list[str]:
    required = [c for c in unmatched if c in REQUIRED]
    initial = [c for c in unmatched if c in INITIAL_STATE_PARAMETERS]
    optional = [c for c in unmatched if c not in REQUIRED and c not in INITIAL_STATE_PARAMETERS]
    lines = []
    if required:
        lines.append(f"# REQUIRED, not matched (map them by hand): {', '.join(required)}")
    if initial:
        frame = [c for c in initial if c in POSITION_PARAMETERS]
        note = (f" (without {', '.join(frame)} the controller flies in a frame shifted onto the FMU's own start)"
                if frame else "")
        lines.append(f"# initial state, not matched: {', '.join(initial)}{note}")
    if optional:
        lines.append(f"# optional, not matched (read as 0 or not sent): {', '.join(optional)}")
    return lines


def _verdict(variables: Sequence[Any], names: dict[str, str]) -> str:
    try:
        check_map(variables, {c: n for c, n in names.items() if n != c})
    except (MapError, Missing) as exc:
        return f"# this map does not bind the FMU yet: {exc}"
    return "# this map binds the FMU"
