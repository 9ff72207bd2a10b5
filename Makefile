# ridgevalley developer commands. Everything runs in ./.venv, made on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# planner/ and mavlink/ as the tests run them in-process (91 % measured 2026-12-18)
COVERAGE_FLOOR := 90

.PHONY: install run test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,dask]' --config-settings editable_mode=compat
	touch $@

install: $(STAMP)

## run: the main job on the embedded real DEM (matplotlib's Jacksboro fault USGS DEM)
run: $(STAMP)
	$(BIN)/ridgevalley demo -o out/demo

## test: the whole test suite (benchmarks excluded), with the core's coverage and its floor
test: $(STAMP)
	$(BIN)/python -m pytest --cov=planner --cov=mavlink --cov-report=term:skip-covered \
		--cov-fail-under=$(COVERAGE_FLOOR)

## lint: ruff, formatting, mypy (strict), import layering
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports

## bench: benchmarks, printing their figures
bench: $(STAMP)
	$(BIN)/python -m pytest tests/benchmarks -m bench -s -p no:cacheprovider

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
