"""Shared fixtures: the FMUs this repo builds (built on demand, skipped when unchanged)."""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_fmu import build


@pytest.fixture(scope="session")
def fmu_paths() -> dict[str, Path]:
    """Paths of the quadrotor and double-integrator FMUs, built from this checkout's sources (and the plant's step
    library with them, so that no test steps through a stale one)."""
    build.build_native()
    return {name: build.build(name) for name in build.MODELS}


@pytest.fixture(scope="session")
def quadrotor_fmu(fmu_paths: dict[str, Path]) -> Path:
    return fmu_paths["quadrotor"]


@pytest.fixture(scope="session")
def double_integrator_fmu(fmu_paths: dict[str, Path]) -> Path:
    return fmu_paths["double_integrator"]


def _serve(fmu: Path):
    from planner_controller.flight.runtime import PlantProcess

    # idle between the tests that use it (for minutes, while others run): the fixture, not the idle
    # timeout, ends it
    process = PlantProcess(fmu, "lockstep", idle_timeout=3600.0)
    address = process.start()
    yield address
    assert process.stop() == 0


@pytest.fixture(scope="session")
def quad_plant(quadrotor_fmu: Path):
    """A lockstep plant process serving the quadrotor FMU; one session after another, for the whole run."""
    yield from _serve(quadrotor_fmu)


@pytest.fixture(scope="session")
def di_plant(double_integrator_fmu: Path):
    """A lockstep plant process serving the double-integrator FMU."""
    yield from _serve(double_integrator_fmu)
