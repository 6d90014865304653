"""FMI 2.0 behaviour of both FMUs: validation, life cycle, FMU state, the source FMU, the wrapper's errors."""

from __future__ import annotations

import ctypes
import os
import shutil
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.build import build_platform_binary
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from plant_fmu.plant import (
    FmuCallError,
    FmuLoadError,
    InitialState,
    MissingVariables,
    Plant,
    UnknownParameter,
)

DT = 0.005
FMI2_FUNCTIONS = (
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
    "fmi2Reset", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal",
    "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate",
    "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative", "fmi2EnterEventMode", "fmi2NewDiscreteStates",
    "fmi2EnterContinuousTimeMode", "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates",
    "fmi2GetDerivatives", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
    "fmi2GetNominalsOfContinuousStates", "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives",
    "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
    "fmi2GetBooleanStatus", "fmi2GetStringStatus",
)
MODELS = ("quadrotor", "double_integrator")


def run(plant: Plant, commands, start: float = 0.0):
    return [plant.step(start + n * DT, DT, a) for n, a in enumerate(commands)]


def commands(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [tuple(row) for row in rng.uniform(-2.0, 2.0, size=(n, 3))]


def rezip_with(fmu: Path, target: Path, edit) -> Path:
    """Copy an FMU, passing its modelDescription.xml through `edit`."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            dst.writestr(item, data)
    return target


@pytest.mark.parametrize("model", MODELS)
def test_validate_fmu_finds_no_problem(fmu_paths, model):
    assert validate_fmu(str(fmu_paths[model])) == []


@pytest.mark.parametrize("model", MODELS)
def test_every_fmi2_function_is_exported(fmu_paths, model, tmp_path):
    unzipped = fmpy.extract(str(fmu_paths[model]), unzipdir=str(tmp_path))
    library = ctypes.CDLL(str(Path(unzipped) / "binaries" / fmpy.platform / f"{model}{fmpy.sharedLibraryExtension}"))
    missing = [name for name in FMI2_FUNCTIONS if not hasattr(library, name)]
    assert missing == []


@pytest.mark.parametrize("model", MODELS)
def test_unsupported_function_returns_error_with_a_message(fmu_paths, model):
    md = read_model_description(str(fmu_paths[model]))
    unzipped = fmpy.extract(str(fmu_paths[model]))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=model, instanceName="probe")
    messages = []
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg: messages.append(msg.decode()))
    from fmpy.logging import addLoggerProxy

    addLoggerProxy(ctypes.byref(callbacks))
    fmu.instantiate(callbacks=callbacks)
    try:
        get_derivatives = fmu.dll.fmi2GetDerivatives  # model exchange: not supported by these FMUs
        get_derivatives.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_size_t]
        get_derivatives.restype = ctypes.c_int
        assert get_derivatives(fmu.component, (ctypes.c_double * 1)(), 1) == 3  # fmi2Error
        assert any("fmi2GetDerivatives" in m and "not supported" in m for m in messages)
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipped, ignore_errors=True)


@pytest.mark.parametrize("model", MODELS)
def test_parameter_start_values_match_the_model_description(fmu_paths, model):
    """The C defaults and modelDescription.xml say the same thing, and every parameter has a unit."""
    md = read_model_description(str(fmu_paths[model]))
    parameters = [v for v in md.modelVariables if v.causality == "parameter"]
    assert parameters
    unzipped = fmpy.extract(str(fmu_paths[model]))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=model, instanceName="probe")
    fmu.instantiate()
    try:
        values = fmu.getReal([v.valueReference for v in parameters])
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipped, ignore_errors=True)
    for var, value in zip(parameters, values, strict=True):
        assert value == float(var.start), var.name
        assert var.unit, var.name
        assert var.description, var.name


def test_simulate_fmu_runs_10_s_of_the_quadrotor(quadrotor_fmu):
    inputs = np.array([(0.0, 0.2, -0.1, 0.05, 0.0)],
                      dtype=[("time", float), ("ax_cmd", float), ("ay_cmd", float), ("az_cmd", float),
                             ("yaw_cmd", float)])
    result = simulate_fmu(str(quadrotor_fmu), stop_time=10.0, output_interval=DT, input=inputs,
                          start_values={"z0": 5.0})
    assert result["time"][-1] == pytest.approx(10.0)
    # about a t^2 / 2 minus the ~50 ms attitude lag
    assert result["x"][-1] == pytest.approx(0.2 * 10.0**2 / 2, rel=0.02)
    assert result["z"][-1] == pytest.approx(5.0 + 0.05 * 10.0**2 / 2, rel=1e-6)


@pytest.mark.parametrize("model", MODELS)
def test_two_instances_are_independent(fmu_paths, model):
    with Plant(fmu_paths[model], instance_name="a") as a, Plant(fmu_paths[model], instance_name="b") as b:
        a.reset(initial=InitialState(pos=(0.0, 0.0, 5.0)))
        b.reset(initial=InitialState(pos=(0.0, 0.0, 5.0)))
        moved = run(a, [(1.0, 0.0, 0.0)] * 200)[-1]
        still = run(b, [(0.0, 0.0, 0.0)] * 200)[-1]
    assert moved.pos[0] > 0.4
    assert still.pos == (0.0, 0.0, 5.0)


@pytest.mark.parametrize("model", MODELS)
def test_reset_restores_the_start_state_exactly(fmu_paths, model):
    with Plant(fmu_paths[model]) as plant:
        initial = InitialState(pos=(1.0, 1.0, 2.0))
        first_start = plant.reset(initial=initial)
        first = run(plant, commands(300))
        second_start = plant.reset(initial=initial)
        second = run(plant, commands(300))
    assert first_start == second_start
    assert first == second


@pytest.mark.parametrize("model", MODELS)
def test_reset_applies_new_parameters(fmu_paths, model):
    with Plant(fmu_paths[model]) as plant:
        assert plant.reset(initial=InitialState(pos=(1.0, 2.0, 3.0))).pos == (1.0, 2.0, 3.0)
        assert plant.reset(initial=InitialState(pos=(4.0, 5.0, 6.0))).pos == (4.0, 5.0, 6.0)


@pytest.mark.parametrize("model", MODELS)
def test_fmu_state_rewinds_bit_for_bit(fmu_paths, model):
    with Plant(fmu_paths[model]) as plant:
        plant.reset(initial=InitialState(pos=(0.0, 0.0, 3.0)))
        run(plant, commands(100, seed=1))
        snapshot = plant.save()
        later = commands(200, seed=2)
        first = run(plant, later, start=100 * DT)
        plant.restore(snapshot)
        second = run(plant, later, start=100 * DT)
        plant.free_snapshot(snapshot)
    assert first == second


@pytest.mark.parametrize("model", MODELS)
def test_serialized_fmu_state_round_trips(fmu_paths, model):
    md = read_model_description(str(fmu_paths[model]))
    unzipped = fmpy.extract(str(fmu_paths[model]))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=model, instanceName="probe")
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        vr = [0, 1, 2]
        fmu.setReal(vr, [0.5, -0.5, 0.25])
        fmu.doStep(0.0, 0.1)
        blob = fmu.serializeFMUstate(fmu.getFMUstate())
        outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        fmu.doStep(0.1, 0.1)
        after = fmu.getReal(outputs)
        fmu.setFMUstate(fmu.deSerializeFMUstate(blob))
        fmu.doStep(0.1, 0.1)
        assert fmu.getReal(outputs) == after
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipped, ignore_errors=True)


@pytest.mark.parametrize("native_step", [True, False])  # one call of the step library, or fmpy's three
@pytest.mark.parametrize("model", MODELS)
def test_do_step_at_the_wrong_communication_point_is_an_error(fmu_paths, model, native_step):
    with Plant(fmu_paths[model], native_step=native_step) as plant:
        assert (plant._step_args is not None) is native_step
        plant.reset()
        plant.step(0.0, DT, (0.0, 0.0, 0.0))
        with pytest.raises(FmuCallError) as info:
            plant.step(3 * DT, DT, (0.0, 0.0, 0.0))
    assert info.value.call == "fmi2DoStep"
    assert info.value.status == 3
    assert "communication point" in str(info.value)


def test_missing_required_variable_is_named(double_integrator_fmu, tmp_path):
    renamed = rezip_with(double_integrator_fmu, tmp_path / "no_vz.fmu",
                         lambda xml: xml.replace('name="vz"', 'name="velocity_z"'))
    with pytest.raises(MissingVariables) as info:
        Plant(renamed)
    assert info.value.missing == ("vz",)
    assert "vz" in str(info.value)


def test_name_map_binds_a_foreign_fmu(double_integrator_fmu, tmp_path):
    def foreign(xml: str) -> str:
        return xml.replace('name="vz"', 'name="velocity_z"').replace('name="ax_cmd"', 'name="u_x"')

    renamed = rezip_with(double_integrator_fmu, tmp_path / "foreign.fmu", foreign)
    with Plant(renamed, variables={"vz": "velocity_z", "ax_cmd": "u_x"}) as plant:
        plant.reset()
        end = run(plant, [(1.0, 0.0, 2.0)] * 200)[-1]
    assert plant.binding.names["vz"] == "velocity_z"
    assert end.vel[0] == pytest.approx(1.0)
    assert end.vel[2] == pytest.approx(2.0)


def test_a_mapped_name_that_is_missing_is_named(double_integrator_fmu):
    with pytest.raises(MissingVariables, match=r"vz \(mapped to speed_z\)"):
        Plant(double_integrator_fmu, variables={"vz": "speed_z"})


def test_unknown_parameter_override_is_rejected(quadrotor_fmu):
    with Plant(quadrotor_fmu) as plant, pytest.raises(UnknownParameter, match="wingspan"):
        plant.reset(parameters={"wingspan": 1.0})


def test_not_an_fmu_is_a_load_error(tmp_path):
    bogus = tmp_path / "bogus.fmu"
    bogus.write_bytes(b"not a zip")
    with pytest.raises(FmuLoadError, match="bogus.fmu"):
        Plant(bogus)
    with pytest.raises(FmuLoadError, match="not found"):
        Plant(tmp_path / "absent.fmu")


def test_source_fmu_rebuilds_with_fmpy(quadrotor_fmu, tmp_path, monkeypatch):
    """The sources/ folder alone is enough for another tool to build the binary (fmpy compile)."""
    # fmpy's build runs cmake, which the venv has through fmpy's own dependency on it
    monkeypatch.setenv("PATH", f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    unzipped = Path(fmpy.extract(str(quadrotor_fmu), unzipdir=str(tmp_path / "unzipped")))
    shutil.rmtree(unzipped / "binaries")
    (tmp_path / "cmake").mkdir()
    build_platform_binary(unzipped, build_dir=tmp_path / "cmake")
    rebuilt = shutil.make_archive(str(tmp_path / "rebuilt"), "zip", unzipped)
    result = simulate_fmu(rebuilt, stop_time=1.0, output_interval=DT, start_values={"z0": 1.0})
    assert result["z"][-1] == pytest.approx(1.0, abs=1e-9)


def test_a_failed_start_up_does_not_break_the_next_reset(quadrotor_fmu):
    """A bad parameter fails initialization half-way; the next reset starts from fmi2Reset and works."""
    with Plant(quadrotor_fmu) as plant:
        with pytest.raises(FmuCallError, match="mass must be positive"):
            plant.reset(parameters={"mass": -1.0})
        assert plant.reset(initial=InitialState(pos=(1.0, 2.0, 3.0))).pos == (1.0, 2.0, 3.0)
        assert plant.step(0.0, DT, (0.0, 0.0, 0.0)).pos == pytest.approx((1.0, 2.0, 3.0))


def test_an_fmu_without_a_binary_for_this_platform_is_a_load_error(double_integrator_fmu, tmp_path):
    stripped = tmp_path / "no_binary.fmu"
    with zipfile.ZipFile(double_integrator_fmu) as src, zipfile.ZipFile(stripped, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item.filename))
    with pytest.raises(FmuLoadError, match="no_binary.fmu"):
        Plant(stripped)
