"""Shared fixtures: the FMUs this repo builds (built on demand, skipped when unchanged)."""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_fmu import build


@pytest.fixture(scope="session")
def fmu_paths() -> dict[str, Path]:
    """Paths of the quadrotor and double-integrator FMUs, built from this checkout's sources."""
    return {name: build.build(name) for name in build.MODELS}


@pytest.fixture(scope="session")
def quadrotor_fmu(fmu_paths: dict[str, Path]) -> Path:
    return fmu_paths["quadrotor"]


@pytest.fixture(scope="session")
def double_integrator_fmu(fmu_paths: dict[str, Path]) -> Path:
    return fmu_paths["double_integrator"]
