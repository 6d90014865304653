"""The step library (plant_fmu/native): an FMI 2.0 co-simulation step in one call makes the plant's three calls
with the plant's arguments, in order, stops at the first that fails and names it; a plant stepped through it
gives the outputs of fmpy's three calls bit for bit, on our FMUs and on a foreign one (a failed step, either way:
tests/test_fmi_behaviour.py); without the library, or with one of another layout, the plant steps through fmpy
as before."""

from __future__ import annotations

import ctypes
import random
import subprocess

import pytest

from plant_fmu import build, native
from plant_fmu.plant import InitialState, Plant, PlantError
from tests.test_plant_swap import FOREIGN_MAP

DT = 0.005  # s


def test_make_fmu_builds_the_library_and_an_fmi2_co_simulation_plant_steps_through_it(fmu_paths):
    assert native.step_function() is not None, f"{native.LIBRARY} is not built"
    with Plant(fmu_paths["quadrotor"]) as plant, Plant(fmu_paths["quadrotor"], native_step=False) as three:
        assert plant._step_args is not None and three._step_args is None
    for other in ("double_integrator_fmi3", "double_integrator_me"):  # other kinds step as they did
        with Plant(build.build(other)) as plant:
            assert plant._step_args is None


def fly(plant: Plant, seed: int, steps: int) -> list[list[float]]:
    """The outputs of `steps` steps with seeded random commands (and yaw), from a reset with a random start."""
    rng = random.Random(seed)
    plant.reset(initial=InitialState(pos=tuple(rng.uniform(-3, 3) for _ in range(3))))
    return [plant.step_outputs(k * DT, DT, [rng.uniform(-4, 4) for _ in range(3)], rng.uniform(-3, 3))
            for k in range(steps)]


@pytest.mark.parametrize(("model", "names"), [("quadrotor", None), ("double_integrator", None),
                                              ("lagged_point", FOREIGN_MAP)])
def test_one_call_gives_the_outputs_of_the_three_calls_bit_for_bit(model, names):
    fmu = build.build(model)
    with Plant(fmu, names) as one, Plant(fmu, names, native_step=False) as three:
        assert one._step_args is not None
        for session in range(3):  # and again after each reset, as a plant serves its sessions
            assert fly(one, session, 1500) == fly(three, session, 1500)


SET = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p)
STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)


@pytest.mark.parametrize("statuses", [(0, 0, 0), (1, 1, 1), (0, 1, 0), (3, 0, 0), (2, 0, 0), (0, 4, 0), (1, 3, 0),
                                      (0, 0, 3), (0, 1, 2)])
def test_the_library_makes_the_three_calls_in_order_and_stops_at_the_first_error(statuses):
    """Stand-in FMU functions (ctypes callbacks) record what they were given and answer `statuses`."""
    made = []
    component, in_vr, out_vr = 0xC0FFEE, (ctypes.c_uint * 3)(7, 8, 9), (ctypes.c_uint * 2)(4, 5)
    values, out = (ctypes.c_double * 3)(1.5, -2.0, 0.25), (ctypes.c_double * 2)()

    def set_real(c, vr, n, v):
        made.append(("set", c, list((ctypes.c_uint * n).from_address(vr)), list((ctypes.c_double * n).from_address(v))))
        return statuses[0]

    def do_step(c, t, dt, no_set_prior):
        made.append(("step", c, t, dt, no_set_prior))
        return statuses[1]

    def get_real(c, vr, n, v):
        made.append(("get", c, list((ctypes.c_uint * n).from_address(vr))))
        (ctypes.c_double * n).from_address(v)[:] = [10.0, 20.0]
        return statuses[2]

    functions = (SET(set_real), STEP(do_step), SET(get_real))  # kept alive while the library calls them
    args = native.StepArgs(*(ctypes.cast(f, ctypes.c_void_p).value for f in functions), component,
                           ctypes.addressof(in_vr), 3, ctypes.addressof(values), ctypes.addressof(out_vr), 2,
                           ctypes.addressof(out), 0)
    status = native.step_function()(ctypes.addressof(args), 1.25, DT)
    failed = next((i for i, s in enumerate(statuses) if s > 1), None)  # fmi2Warning = 1 lets a step go on
    expected = [("set", component, [7, 8, 9], [1.5, -2.0, 0.25]), ("step", component, 1.25, DT, 1),
                ("get", component, [4, 5])][:3 if failed is None else failed + 1]
    assert made == expected
    assert status == statuses[len(expected) - 1]
    assert native.CALLS[args.call - 1] == native.CALLS[len(expected) - 1]
    assert list(out) == ([10.0, 20.0] if failed is None or failed == 2 else [0.0, 0.0])


def test_without_the_library_or_with_one_of_another_layout_the_plant_steps_through_fmpy(fmu_paths, tmp_path,
                                                                                          monkeypatch):
    other = tmp_path / native.LIBRARY.name
    subprocess.run(["gcc", *build.CFLAGS, "-DFMI2_STEP_ABI=2", "-o", str(other), str(native.SOURCE)], check=True)
    expected = None
    for library in (tmp_path / "missing.so", other):
        monkeypatch.setattr(native, "LIBRARY", library)
        native.step_function.cache_clear()
        try:
            assert native.step_function() is None
            with Plant(fmu_paths["quadrotor"]) as plant:
                assert plant._step_args is None
                found = fly(plant, 5, 200)
        finally:
            native.step_function.cache_clear()
        expected = expected or found
        assert found == expected
    monkeypatch.undo()
    with Plant(fmu_paths["quadrotor"]) as plant:
        assert plant._step_args is not None and fly(plant, 5, 200) == expected


def test_with_an_fmi_call_logger_the_three_calls_go_through_fmpy_and_are_logged(fmu_paths):
    with Plant(fmu_paths["double_integrator"]) as plant, Plant(fmu_paths["double_integrator"]) as plain:
        plant.reset()
        plain.reset()
        logged = []
        plant._fmu.fmiCallLogger = logged.append
        for k in range(3):
            assert plant.step_outputs(k * DT, DT, (0.5, -1.0, 2.0)) == plain.step_outputs(k * DT, DT, (0.5, -1.0, 2.0))
        calls = [line.split("(")[0] for line in logged if line.startswith("fmi2")]
        assert calls == ["fmi2SetReal", "fmi2DoStep", "fmi2GetReal"] * 3


def test_a_closed_plant_refuses_a_step_instead_of_calling_into_the_freed_instance(fmu_paths):
    plant = Plant(fmu_paths["quadrotor"])
    plant.reset()
    plant.step(0.0, DT, (0.0, 0.0, 0.0))
    plant.close()
    assert plant._step_args is None
    with pytest.raises(PlantError, match="the plant is closed"):
        plant.step(DT, DT, (0.0, 0.0, 0.0))
