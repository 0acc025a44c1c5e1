# Uncertainty-aware drone racing pipeline. `make help` lists the targets.
SCALE ?= default
ARGS ?=
PYTEST_ARGS ?=
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.DEFAULT_GOAL := help
.PHONY: help setup all collect fly test bench lint clean-data

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-16s %s\n", $$1, $$2}'
	@echo "  variables: SCALE=smoke|default|paper (now $(SCALE)), ARGS=\"hydra overrides\""

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP) ## create .venv and install the package with its test extras

all: collect ## run every stage in order at SCALE

collect: setup ## perception + policy datasets -> datasets/$(SCALE)/
	$(PY) -m pipeline.collect scale=$(SCALE) $(ARGS)

fly: setup ## fly the expert on seeded tracks (ARGS="track.radius_noise=1.5 track.height_noise=2.5")
	$(PY) -m pipeline.fly scale=$(SCALE) $(ARGS)

test: setup ## run the test suite (real pybullet, PyFlyt, HDF5 and MLflow; smoke scale)
	$(PY) -m pytest -q $(PYTEST_ARGS)

bench: setup ## benchmarks, logged to MLflow with stage=bench
	$(PY) -m benchmarks.run scale=$(SCALE) $(ARGS)

lint: setup ## ruff
	$(PY) -m ruff check pipeline tests benchmarks

clean-data: ## remove datasets/$(SCALE)
	rm -rf datasets/$(SCALE)
