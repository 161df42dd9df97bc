# Two entry points for a fresh machine: `make table` (main job) and `make test` (tests).
# Both create the virtual environment on first use; a second run installs nothing.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CORES ?= 2
PROFILE ?= default
# The target goes before --configfile, which would otherwise take it for one more config file.
RESULTS = $(shell grep -E '^results_dir:' configs/$(PROFILE).yaml | awk '{print $$2}')
MAIN_TABLE = $(or $(RESULTS),results)/main_table.csv

.PHONY: venv table tables smoke test test-main-job test-slow test-all lint dryrun report verl clean-results

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# torch first, alone, so that the CPU wheel is the one that satisfies every later requirement.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev,api,demo]'
	$(BIN)/pip install --quiet --no-deps verl==0.9.1 || echo "verl not installed: its adapter tests will be skipped"
	$(BIN)/pip install --quiet tensordict hydra-core omegaconf codetiming || true
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $(STAMP)

venv: $(STAMP)

# --rerun-incomplete: a job killed mid-run is redone, and the long ones go on from their own checkpoints
# (not declared outputs, so Snakemake keeps them); without it a killed run refuses to start again.
table: $(STAMP)
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/snakemake $(MAIN_TABLE) --cores $(CORES) --configfile configs/$(PROFILE).yaml --rerun-incomplete

# Every table of the paper on a profile (ablations, reward and data studies, Toolshed and robot tables), checked.
tables: $(STAMP)
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/snakemake all paper_tables --cores $(CORES) --configfile configs/$(PROFILE).yaml --rerun-incomplete

# CI's end-to-end check: the smoke profile runs the whole DAG, then every table is checked for rows and ranges.
smoke: $(STAMP)
	$(MAKE) tables PROFILE=smoke
	$(BIN)/spacetools tables check results/smoke --require main_table ablation_table interactive_rl_table reward_ablation data_composition toolshed_tables toolshed_comparison robot_table failure_breakdown
	$(BIN)/python benchmarks/bench_workflow.py results/smoke

# Snakemake's HTML report (tables and figures of the last run of the profile).
report: $(STAMP)
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/snakemake all paper_tables --report $(or $(RESULTS),results)/report.html --configfile configs/$(PROFILE).yaml

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The README's main job (`make table`) on the smoke profile, in a scratch copy of the repository (a slow test).
test-main-job: $(STAMP)
	$(BIN)/python -m pytest -q -m slow tests/test_workflow.py::test_readme_main_job_command_runs_on_the_smoke_profile

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m 'slow or not slow'

lint: $(STAMP)
	$(BIN)/ruff check src tests
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/snakemake --lint --configfile configs/$(PROFILE).yaml

dryrun: $(STAMP)
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/snakemake $(MAIN_TABLE) -n --configfile configs/$(PROFILE).yaml
