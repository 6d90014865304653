"""A run's start-up and shut-down (issue 15, item 3): what a fixed-route run imports, the figures made optional
and outside pyplot, and the spare plant interpreter the command line starts first. How long these take is
measured by `python -m bench.startup`, never asserted here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from planner_controller import cli
from planner_controller.flight import plant_spawn

REPO = Path(__file__).resolve().parent.parent
# Modules that a fixed route, flown without figures or recording, has no use for (pyarrow it has: the trace).
HEAVY = ("matplotlib", "spot", "buddy", "networkx", "automata", "dask", "distributed", "scipy.ndimage", "scipy.sparse",
         "rerun")
WAIT_S = 120.0  # s, generous bound on a subprocess that must end
IMAGES = (".png", ".svg", ".pdf", ".gif")
RUN_AND_LIST = """
import json, sys
from planner_controller import cli
code = cli.main(sys.argv[1:])
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def imported(code: str, *argv: str) -> dict:
    """The last line that `code` prints as JSON, run in a fresh interpreter with argv."""
    done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, cwd=REPO,
                          timeout=WAIT_S)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def heavy(modules: list[str]) -> list[str]:
    return [m for m in modules if m.split(".")[0] in HEAVY or m in HEAVY]


def short_route(tmp_path: Path, fmu: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(f"""name = "short"
[environment]
shape = [6, 6, 4]
cell_size = 1.0
[route]
cells = [[1, 1, 1], [1, 2, 1], [2, 2, 1]]
[plant]
fmu = {json.dumps(str(fmu))}
[run]
duration = 30.0
""")
    return path


def test_the_command_line_imports_neither_numpy_nor_anything_heavy_before_it_starts_the_plant():
    found = imported("import json, sys, planner_controller.cli; print(json.dumps({'modules': sorted(sys.modules)}))")
    assert heavy(found["modules"]) == []
    assert "numpy" not in found["modules"]  # the spare plant is on its way before numpy loads


def test_the_command_line_reads_the_package_metadata_only_for_version():
    found = imported("import json, sys\nfrom planner_controller import cli\n"
                     "cli.parser().parse_args(['run', 'x.toml'])\nprint(json.dumps({'modules': sorted(sys.modules)}))")
    assert "importlib.metadata" not in found["modules"]  # ~20 ms of a run's start-up


@pytest.mark.parametrize("figures", [False, True])
def test_a_fixed_route_run_imports_no_mission_stack_and_no_figures_means_no_images(
        double_integrator_fmu, tmp_path, figures):
    out = tmp_path / "runs"
    flags = ["--no-recording"] + ([] if figures else ["--no-figures"])
    found = imported(RUN_AND_LIST, "run", str(short_route(tmp_path, double_integrator_fmu)), "--out", str(out),
                     *flags)
    assert found["code"] == 0
    (folder,) = out.iterdir()
    images = sorted(p.name for p in folder.iterdir() if p.suffix in IMAGES)
    first, last = json.loads((folder / "metrics.json").read_text())["loop_wall_clock_s"]
    assert first <= last
    if figures:
        assert images == ["tracking_error.png", "trajectory_3d.png", "trajectory_xy.png"]
        assert {m.split(".")[0] for m in heavy(found["modules"])} == {"matplotlib"}
        assert "matplotlib.pyplot" not in found["modules"]  # figures outside pyplot: no backend chosen
    else:
        assert images == []
        assert heavy(found["modules"]) == []


def test_a_mission_still_loads_the_mission_stack():
    """Loading reads syntax and ranges only; checking the mission's meaning (what a run does first) loads it."""
    found = imported("import json, sys\nfrom planner_controller.scenario import load\n"
                     "load('scenarios/surveillance.toml').compile_mission()\n"
                     "print(json.dumps({'modules': sorted(sys.modules)}))")
    assert {"spot", "automata", "networkx"} <= set(found["modules"])


def test_importing_every_module_chooses_no_matplotlib_backend():
    code = """
import importlib, json, pkgutil, sys
import planner_controller, plant_fmu, protocol
for package in (planner_controller, plant_fmu, protocol):
    for module in pkgutil.iter_modules(package.__path__):
        if module.name != "__main__":
            importlib.import_module(f"{package.__name__}.{module.name}")
print(json.dumps({"modules": sorted(sys.modules)}))
"""
    assert "matplotlib" not in imported(code)["modules"]


def test_an_unused_spare_plant_exits_zero_without_a_word():
    proc, lifeline = plant_spawn.spawn()
    plant_spawn.os.close(lifeline)  # as discard_spare does: stdin ends before any command line
    out, err = proc.communicate(timeout=WAIT_S)
    assert (proc.returncode, out, err) == (0, "", "")


@pytest.mark.parametrize("sent", [b"\x00\x00\x00\x05[1,2]", b"\x00\x00\x00\x04nope", b"\xff\xff\xff\xff",
                                  plant_spawn.encode_args(["--args-stdin"]), b"\x00\x00\x00\x09[\"--fmu\""])
def test_a_bad_command_line_on_stdin_is_one_line_and_exit_2(sent):
    proc, lifeline = plant_spawn.spawn()
    plant_spawn.os.write(lifeline, sent)
    plant_spawn.os.close(lifeline)
    out, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith("plant_fmu: stdin: --args-stdin: expected")


def test_a_spare_handed_its_command_line_serves_as_if_started_with_it(double_integrator_fmu):
    from planner_controller.flight.runtime import PlantProcess

    plant_spawn.spawn_spare()
    process = PlantProcess(double_integrator_fmu, "lockstep", key=b"k" * 32)
    try:
        process.start()
        assert plant_spawn.take_spare() is None  # taken over by the PlantProcess
        assert process.proc.args[-1] == plant_spawn.ARGS_STDIN
    finally:
        assert process.stop() == 0
    assert "plant_fmu: stopped (signal); sessions=0" in process.output


def spare_of(monkeypatch: pytest.MonkeyPatch) -> list[plant_spawn.Spawned]:
    """Record every plant interpreter spawned from now on."""
    spawned: list[plant_spawn.Spawned] = []
    real = plant_spawn.spawn

    def recorded() -> plant_spawn.Spawned:
        spawned.append(real())
        return spawned[-1]

    monkeypatch.setattr(plant_spawn, "spawn", recorded)
    return spawned


def test_a_run_refused_before_its_plant_leaves_no_spare_behind(monkeypatch, tmp_path, capsys):
    spawned = spare_of(monkeypatch)
    assert cli.main(["run", str(tmp_path / "missing.toml"), "--out", str(tmp_path)]) == cli.EXIT_BAD_INPUT
    assert "missing.toml" in capsys.readouterr().err
    (spare,) = spawned
    assert spare[0].returncode == 0  # reaped: its stdin ended, and it exited
    assert plant_spawn.take_spare() is None


@pytest.mark.parametrize("argv", [["run", "{scenario}", "--link", "inproc", "--no-figures", "--no-recording"],
                                  ["limits"]])
def test_a_spare_started_on_a_guess_for_a_command_that_needs_none_is_discarded(monkeypatch, tmp_path, argv,
                                                                               double_integrator_fmu, capsys):
    # python -m planner_controller starts the spare before argparse has read the command line (__main__.py)
    spawned = spare_of(monkeypatch)
    plant_spawn.spawn_spare()
    found = []
    real = cli.command

    def command(args):
        found.append(spawned[0][0].returncode)  # the spare, as the command starts
        return real(args)

    monkeypatch.setattr(cli, "command", command)
    scenario = str(short_route(tmp_path, double_integrator_fmu))
    assert cli.main([a.format(scenario=scenario) for a in argv] + (["--out", str(tmp_path)] if argv[0] == "run"
                                                                   else [])) == 0
    assert found == [0]  # discarded before the command ran: its stdin ended, it exited, it was reaped
    assert plant_spawn.take_spare() is None


@pytest.mark.parametrize("argv", [["run"], ["run", "x.toml", "--no-such-flag"], ["run", "--help"]])
def test_a_command_line_that_argparse_refuses_leaves_no_spare_behind(monkeypatch, argv, capsys):
    spawned = spare_of(monkeypatch)
    plant_spawn.spawn_spare()
    with pytest.raises(SystemExit):
        cli.main(argv)
    (spare,) = spawned
    assert spare[0].returncode == 0
    assert plant_spawn.take_spare() is None


def test_python_m_planner_controller_starts_a_runs_plant_before_it_imports_the_command_line(tmp_path,
                                                                                           double_integrator_fmu):
    # the spare comes first of all: before cli (and numpy), so a run that needs it finds it started, and uses it
    code = ("import runpy, sys\n"
            "from planner_controller.flight import plant_spawn\n"
            "real = plant_spawn.spawn\n"
            "def spawn():\n"
            "    print('spawned', 'planner_controller.cli' in sys.modules, 'numpy' in sys.modules, flush=True)\n"
            "    return real()\n"
            "plant_spawn.spawn = spawn\n"
            "sys.argv = ['planner_controller', *sys.argv[1:]]\n"
            "runpy.run_module('planner_controller', run_name='__main__', alter_sys=True)\n")
    done = subprocess.run([sys.executable, "-c", code, "run", str(short_route(tmp_path, double_integrator_fmu)),
                           "--out", str(tmp_path / "runs"), "--no-figures", "--no-recording"], capture_output=True,
                          text=True, cwd=REPO, timeout=WAIT_S)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[0] == "spawned False False"
    assert done.stdout.count("spawned") == 1  # the run took that spare over: no second plant


def test_the_startup_benchmark_tells_compiled_bytecode_from_missing_or_stale(tmp_path):
    import compileall
    import os

    from bench.startup import stale_bytecode

    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    module = package / "mod.py"
    module.write_text("X = 1\n")
    assert stale_bytecode(tmp_path, ("pkg",)) == (2, ["pkg/__init__.py", "pkg/mod.py"])  # never compiled
    assert compileall.compile_dir(package, quiet=1)
    assert stale_bytecode(tmp_path, ("pkg",)) == (2, [])
    module.write_text("X = 22\n")  # edited since: another size
    assert stale_bytecode(tmp_path, ("pkg",)) == (2, ["pkg/mod.py"])
    assert compileall.compile_dir(package, quiet=1)
    stat = module.stat()
    os.utime(module, (stat.st_atime, stat.st_mtime + 10))  # same size, touched
    assert stale_bytecode(tmp_path, ("pkg",)) == (2, ["pkg/mod.py"])
