# The user's interface. Every target bootstraps what it needs: `make test` and `make run` work on a fresh clone.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
FMU_DIR := build/fmu
FMU_SOURCES := $(wildcard plant_fmu/fmus/*/*.c plant_fmu/fmus/*/*.h plant_fmu/fmus/*/*.xml) plant_fmu/build.py
FMUS := $(FMU_DIR)/quadrotor.fmu $(FMU_DIR)/double_integrator.fmu

FMU ?= $(FMU_DIR)/quadrotor.fmu
PORT ?= 47800
MODE ?= lockstep

.PHONY: install fmu plant test lint bench clean

install: $(STAMP) $(FMUS)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

$(FMUS) &: $(STAMP) $(FMU_SOURCES)
	$(PY) -m plant_fmu.build

fmu: $(STAMP)
	$(PY) -m plant_fmu.build

test: install
	$(PY) -m pytest -q

lint: $(STAMP)
	$(PY) -m ruff check .

bench: install
	$(PY) -m bench

clean:
	rm -rf build runs .pytest_cache .ruff_cache .hypothesis
	find . -name __pycache__ -type d -prune -not -path './$(VENV)/*' -exec rm -rf {} +
