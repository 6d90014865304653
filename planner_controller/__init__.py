"""Receding-horizon LTL planning and hierarchical hybrid control of quadrotors, flown against an FMU.

The Python API (the same runs as `python -m planner_controller run`)::

    import planner_controller as pc

    scenario = pc.load_scenario("scenarios/surveillance.toml", overrides={"vehicle.v_max": 0.8})
    run = pc.fly(scenario, mode="lockstep")      # a Run: .status, .metrics, .events, .trace, .folder
    run.trace["error"].max(), run.metrics["bound_m"]
    run.plot("trajectory_3d")                    # a matplotlib figure; run.to_pandas() with pandas

- `load_scenario(path | dict, overrides=...)`: a validated Scenario (docs/scenarios.md has every key);
- `fly(scenario, fmu=..., mode=..., link="udp", ...) -> Run`: flies it, writes its run folder and, by
  default, its Rerun recording (recording.rrd);
- `Run`, also `Run.open(folder)` for an earlier run; `replay_run(run, fmu=...)` (or `run.replay()`);
  `tune_gains(controller, objective, scenario)`; `run_sweep(path, ["vehicle.v_max=0.4:1.6:0.2", ...])`, the
  `sweep` command's grid on Dask (its table: .parquet, .csv).

Importing the package is light: numpy, matplotlib, Spot and rerun load only when a function needs them.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

DISTRIBUTION = "quadrotor-hybrid"  # the name pyproject.toml gives the package

__all__ = ["Replay", "Run", "Scenario", "ScenarioError", "fly", "load_scenario", "replay_run", "run_sweep",
           "tune_gains", "__version__"]

_EXPORTS = {"Run": "api", "Replay": "api", "fly": "api", "load_scenario": "api", "replay_run": "api",
            "tune_gains": "api", "run_sweep": "api", "Scenario": "scenario", "ScenarioError": "scenario"}

if TYPE_CHECKING:
    from planner_controller.api import Replay, Run, fly, load_scenario, replay_run, run_sweep, tune_gains
    from planner_controller.scenario import Scenario, ScenarioError


def version() -> str:
    """The installed package's version, from its metadata (pyproject.toml)."""
    from importlib import metadata

    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"


def __getattr__(name: str) -> Any:
    """The API's names, imported on first use (PEP 562); __version__ too."""
    if name == "__version__":
        return version()
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'planner_controller' has no attribute {name!r}")
    return getattr(import_module(f"planner_controller.{module}"), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
