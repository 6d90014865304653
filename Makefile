# The user's interface. Every target bootstraps what it needs: `make test` and `make run` work on a fresh clone.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
FMU_DIR := build/fmu
FMU_SOURCES := $(wildcard plant_fmu/fmus/*/*.c plant_fmu/fmus/*/*.h plant_fmu/fmus/*/*.xml) plant_fmu/build.py
FMU_SOURCES += plant_fmu/native/fmi2_step.c plant_fmu/native/__init__.py
# the FMUs, and the step library plant_fmu/plant.py steps an FMI 2.0 FMU through (built by the same command)
FMUS := $(FMU_DIR)/quadrotor.fmu $(FMU_DIR)/double_integrator.fmu build/native/libfmi2_step.so
# The project's bytecode, compiled ahead. An editable install leaves it to the interpreter to write on first
# import, which an environment with PYTHONDONTWRITEBYTECODE forbids: then every process compiles every module
# it imports anew (about a third of a run's start-up, bench/startup.py). A stale .pyc is never used: Python
# checks it against its source's mtime and size and compiles that module in memory instead.
PACKAGES := planner_controller plant_fmu protocol
PY_SOURCES := $(shell find $(PACKAGES) -name '*.py')
BYTECODE := $(VENV)/.bytecode

FMU ?= $(FMU_DIR)/quadrotor.fmu
PORT ?= 47800
MODE ?= lockstep
HOST ?= 127.0.0.1
SCENARIO ?= scenarios/surveillance.toml
OUT ?= runs
FMU_ARG = $(if $(filter command line environment,$(origin FMU)),--fmu $(FMU))
# the link key file (32 bytes, mode 0600) for plant, controller and run; `make key KEY=FILE` makes one
KEY ?=
KEY_ARG = $(if $(KEY),--key $(KEY))
MODE_ARG = $(if $(filter command line environment,$(origin MODE)),--mode $(MODE))
# MAP="ax_cmd=acc_x x=pos_x ...": a name map onto a foreign FMU's variables (`python -m plant_fmu inspect FMU`)
MAP_ARG = $(foreach item,$(MAP),--map $(item))
# NO_FIGURES=1: run and controller write no figures
FIGURES_ARG = $(if $(NO_FIGURES),--no-figures)
CONTROLLER ?= pd
OBJECTIVE ?= ramp
# tune takes the section 6.2 comparison route unless SCENARIO is given (a fixed-route scenario)
COMPARISON := scenarios/routes/comparison.toml
TUNE_SCENARIO = $(if $(filter command line environment,$(origin SCENARIO)),$(SCENARIO),$(COMPARISON))
TUNE_ARGS = $(if $(SEED),--seed $(SEED)) $(if $(WORKERS),--workers $(WORKERS))
TUNE_ARGS += $(if $(MAX_EVALS),--max-evals $(MAX_EVALS))
# sweep: SET="KEY=VALUES ..." (each word one --set), optional SCHEDULER=tcp://HOST:PORT, WORKERS, UNTIL=KEY, OUT
SWEEP_ARGS = $(foreach setting,$(SET),--set $(setting)) $(if $(SCHEDULER),--scheduler $(SCHEDULER))
SWEEP_ARGS += $(if $(WORKERS),--workers $(WORKERS)) $(if $(UNTIL),--until-unsafe $(UNTIL))
SWEEP_ARGS += $(if $(filter command line environment,$(origin OUT)),--out $(OUT))
# experiments and sweep: LINK=udp flies every run against plant processes (default: inproc, the FMU in the worker)
LINK_ARG = $(if $(LINK),--link $(LINK))

.PHONY: install fmu plant controller run replay experiments tune sweep test lint bench clean key

install: $(STAMP) $(FMUS) $(BYTECODE)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

$(BYTECODE): $(STAMP) $(PY_SOURCES)
	$(PY) -m compileall -q $(PACKAGES)
	touch $@

$(FMUS) &: $(STAMP) $(FMU_SOURCES)
	$(PY) -m plant_fmu.build

fmu: $(STAMP)
	$(PY) -m plant_fmu.build

# the plant process alone, serving FMU on PORT (for `make controller`)
plant: install
	$(PY) -m plant_fmu --fmu $(FMU) --port $(PORT) --mode $(MODE) --bind $(HOST) $(KEY_ARG) $(MAP_ARG)

# the controller alone, against a plant started by `make plant`
controller: install
	$(PY) -m planner_controller run $(SCENARIO) --plant $(HOST):$(PORT) --out $(OUT) $(MODE_ARG) $(KEY_ARG) $(FIGURES_ARG)

# both processes: the controller starts its own plant and stops it afterwards
run: install
	$(PY) -m planner_controller run $(SCENARIO) --out $(OUT) $(FMU_ARG) $(MODE_ARG) $(KEY_ARG) $(MAP_ARG) $(FIGURES_ARG)

replay: install
	@test -n "$(RUN)" || { echo "make replay: set RUN=runs/<run folder>"; exit 2; }
	$(PY) -m planner_controller replay $(RUN) $(FMU_ARG) $(MAP_ARG)

# the thesis's chapter-6 experiments, ours beside them: runs/experiments-<UTC stamp>/report.md (QUICK=1: reduced;
# ONLY=E1,E3: those experiments alone, with those they need)
experiments: install
	$(PY) -m planner_controller experiments $(if $(QUICK),--quick) $(if $(ONLY),--only $(ONLY)) $(LINK_ARG)

# tune the gains on the FMU: runs/tune-<controller>-<objective>-<UTC stamp>/ with gains.toml and report.md
tune: install
	$(PY) -m planner_controller tune --controller $(CONTROLLER) --objective $(OBJECTIVE) \
		--scenario $(TUNE_SCENARIO) --out $(OUT) $(FMU_ARG) $(MAP_ARG) $(TUNE_ARGS)

# a scenario over the product of overrides, on Dask (a local cluster, or SCHEDULER's): table, figure, resumable
sweep: install
	@test -n "$(SET)" || { echo 'make sweep: set SET="KEY=VALUES ...", e.g. SET="vehicle.v_max=0.4:1.6:0.2"'; exit 2; }
	$(PY) -m planner_controller sweep $(SCENARIO) $(SWEEP_ARGS) $(LINK_ARG)

# the suite's temporary folders live in this clone (build/pytest), not in a /tmp folder every clone shares
test: install
	$(PY) -m pytest -q --basetemp=build/pytest

lint: $(STAMP)
	$(PY) -m ruff check .

bench: install
	$(PY) -m bench

# a fresh link key: 32 random bytes in a new file of mode 0600
key:
	@test -n "$(KEY)" || { echo "make key: set KEY=<file to create>"; exit 2; }
	@test ! -e "$(KEY)" || { echo "make key: $(KEY) exists; remove it first"; exit 2; }
	(umask 077 && head -c 32 /dev/urandom > "$(KEY)")

clean:
	rm -rf build runs .pytest_cache .ruff_cache .hypothesis $(BYTECODE)
	find . -name __pycache__ -type d -prune -not -path './$(VENV)/*' -exec rm -rf {} +
