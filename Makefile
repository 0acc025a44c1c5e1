# Uncertainty-aware drone racing pipeline. `make help` lists the targets.
SCALE ?= default
ARGS ?=
PYTEST_ARGS ?=
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.DEFAULT_GOAL := help
UI_PORT ?= 5000
UI_STORE = $${MLFLOW_TRACKING_URI:-sqlite:///$(CURDIR)/mlruns/mlflow.db}
.PHONY: help setup lock all collect train-vae train-ensemble eval study ladder attitude cautious dagger compare report figures sweep fly ui test test-fast test-faults bench lint clean-data

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-16s %s\n", $$1, $$2}'
	@echo "  variables: SCALE=smoke|default|paper (now $(SCALE)), ARGS=\"hydra overrides\""

$(STAMP): pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

setup: $(STAMP) ## create .venv and install the package with its test extras, at constraints.txt's versions

LOCK_VENV := .lock-venv
lock: ## re-resolve pyproject.toml's ranges in a scratch venv and pin the result in constraints.txt
	rm -rf $(LOCK_VENV) && python3 -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install -q --upgrade pip
	$(LOCK_VENV)/bin/python -m pip install -q torch==2.13.0
	$(LOCK_VENV)/bin/python -m pip install -q -e '.[test]'
	{ sed -n '/^#/p' constraints.txt; \
	  $(LOCK_VENV)/bin/python -m pip freeze --exclude-editable | sed 's/+cpu$$//'; } > constraints.txt.tmp
	mv constraints.txt.tmp constraints.txt && rm -rf $(LOCK_VENV)

all: collect train-vae train-ensemble dagger eval report ## the main job: every stage of the paper's pipeline in order at SCALE

collect: setup ## perception, policy and held-out datasets -> datasets/$(SCALE)/
	$(PY) -m pipeline.stages.collect scale=$(SCALE) $(ARGS)

train-vae: setup ## CM-VAE on the perception set -> MLflow run (stage=train-vae)
	$(PY) -m pipeline.stages.train_vae scale=$(SCALE) $(ARGS)

train-ensemble: setup ## BC baseline + policy ensemble on the frozen encoder -> MLflow runs
	$(PY) -m pipeline.stages.train_ensemble scale=$(SCALE) $(ARGS)

eval: setup ## Table 1 (closed-loop flights) and the uncertainty-quality scores
	$(PY) -m pipeline.stages.eval scale=$(SCALE) $(ARGS)
	$(PY) -m pipeline.stages.uncertainty scale=$(SCALE) $(ARGS)

dagger: setup ## on-policy rounds: fly the policies, expert labels, retrain on policy + dagger.h5
	$(PY) -m pipeline.stages.dagger scale=$(SCALE) $(ARGS)

study: setup ## powered Table 1: study.seeds trainings x study.tracks tracks, paired intervals (not in make all)
	$(PY) -m pipeline.stages.study scale=$(SCALE) $(ARGS)

ladder: setup ## the oracle ladder as a study: BC on z, true gate pose, odometry, attitude (not in make all)
	$(PY) -m pipeline.stages.study scale=$(SCALE) study=ladder $(ARGS)

attitude: setup ## the ranking on camera + IMU attitude: BC-att, BCE-UI1/3/5-att as a study (not in make all)
	$(PY) -m pipeline.stages.study scale=$(SCALE) study=attitude $(ARGS)

cautious: setup ## BCE-UI5 slowed where its members disagree, beside BC and BCE-UI5 on the harder tracks (not in make all)
	$(PY) -m pipeline.stages.study scale=$(SCALE) study=cautious $(ARGS)

compare: setup ## closed-loop sweeps of policy.propagation and policy.action (BCE-UI5; not in make all)
	$(PY) -m pipeline.sweep --param policy.propagation=mc,unscented,mean \
		scale=$(SCALE) "eval.models=[BCE-UI5]" $(ARGS)
	$(PY) -m pipeline.sweep --param policy.action=mean,mode \
		scale=$(SCALE) "eval.models=[BCE-UI5]" $(ARGS)

report: setup ## one self-contained HTML page from MLflow -> reports/$(SCALE)/report.html
	$(PY) -m pipeline.stages.report scale=$(SCALE) $(ARGS)

sweep: setup ## e.g. make sweep SWEEP="--param samples=1,3,5"
	$(PY) -m pipeline.sweep $(SWEEP) scale=$(SCALE) $(ARGS)

figures: setup ## the README's pictures from the latest runs of SCALE -> docs/figures/
	$(PY) -m pipeline.stages.figures scale=$(SCALE) $(ARGS)

# The server would create a new store's tables without the stages' lock: it opens the store first.
ui: setup ## MLflow UI of the project's store (MLFLOW_TRACKING_URI if set) on http://127.0.0.1:$(UI_PORT)
	$(PY) -c 'import sys; from pipeline.tracking import open_store; open_store(sys.argv[1])' "$(UI_STORE)"
	"$(VENV)/bin/mlflow" server --backend-store-uri "$(UI_STORE)" --host 127.0.0.1 --port $(UI_PORT)

fly: setup ## fly the expert on seeded tracks (ARGS="track.radius_noise=1.5 track.height_noise=2.5")
	$(PY) -m pipeline.stages.fly scale=$(SCALE) $(ARGS)

test: setup ## run the test suite (real pybullet, PyFlyt, HDF5 and MLflow; smoke scale)
	$(PY) -m pytest -q $(PYTEST_ARGS)

bench: setup ## benchmarks, logged to MLflow with stage=bench
	$(PY) -m benchmarks.run scale=$(SCALE) $(ARGS)

lint: setup ## ruff (lint rules, formatting) and mypy (types of pipeline/, settings in pyproject.toml)
	$(PY) -m ruff check pipeline tests benchmarks docs/analysis
	$(PY) -m ruff format --check pipeline tests benchmarks docs/analysis
	$(PY) -m mypy

test-fast: setup ## the unit tests only, about a minute (pytest -m "not slow and not faults")
	$(PY) -m pytest -q -m "not slow and not faults" $(PYTEST_ARGS)

test-faults: setup ## the fault suite at 5 stop points per stage (make test stops each stage at 2)
	FAULT_POINTS=$(or $(FAULT_POINTS),5) $(PY) -m pytest -q -m faults $(PYTEST_ARGS)

clean-data: ## remove datasets/$(SCALE)
	rm -rf datasets/$(SCALE)
