# anodec: the two commands of the README are `make reproduce` and `make test`.
# Each creates or updates the local virtual environment .venv from pyproject.toml
# (versions pinned by constraints.txt), so nothing is installed by hand.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
JOBS   ?= 2
SETUP  ?= all
SEED   ?= 0

.PHONY: all venv lint test test-fast test-lab reproduce bench bench-quality lab data clean

all: test

$(STAMP): pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[notebooks,test]'
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (anodec)" >/dev/null
	$(BIN)/python -m anodec warmup
	@touch $(STAMP)

venv: $(STAMP)

## Lint (ruff, notebooks included) and types (basedpyright, basic mode), configured in pyproject.toml.
lint: $(STAMP)
	$(BIN)/ruff check anodec tests benchmarks notebooks
	$(BIN)/basedpyright -p pyproject.toml

## Lint and types, then unit, property, smoke and rig tests, plus every notebook under nbval in quick mode.
test: lint
	ANODEC_QUICK=1 $(BIN)/python -m pytest -q -m "not slow" tests notebooks --nbval-lax -p no:cacheprovider

## JupyterLab in a real browser (not part of `make test`): notebook 01 in headless Chromium, quick mode, a figure must render;
## then the explorer (10), whose family dropdown is changed and whose widget figure must redraw; then the design report's
## figures in the same Chromium (`make test` runs that check too where chromium is installed).
## Installs what it needs: the lab-test extra (Playwright from PyPI) and, only if missing, Debian's chromium package.
## Playwright drives the system chromium (`playwright install` is never run).
test-lab: $(STAMP)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[notebooks,test,lab-test]'
	@command -v chromium >/dev/null 2>&1 || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium)
	$(BIN)/python tests/lab_smoke.py
	$(BIN)/python -m pytest -q -p no:cacheprovider tests/test_design_report.py -k chromium
	$(BIN)/python tests/lab_smoke.py --notebook 10_explorer.ipynb --widget

## Only the library tests (no notebooks).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" tests

## Everything: both setups at paper scale through papermill, then Table I. FORCE=1 retrains.
## Ends with `anodec reproduce --check`: the regenerated tables against the committed ones, within the stated tolerances.
reproduce: $(STAMP)
	$(BIN)/python -m anodec reproduce --setup $(SETUP) --seed $(SEED) --jobs $(JOBS) $(if $(FORCE),--force,)
	$(if $(filter all,$(SETUP)),$(BIN)/python -m anodec reproduce --check,)

## Regenerate the raw data in data/ from the twin (bit for bit).
data: $(STAMP)
	$(BIN)/python -m anodec.paper.datasets --out data

## Training-speed and deployment benchmarks (installs the optional JAX comparison), then the README block.
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[bench]'
	$(BIN)/python benchmarks/train_speed.py --dtype f32 --markdown benchmarks/results.md
	$(BIN)/python benchmarks/controller_deploy.py --markdown benchmarks/results.md
	$(BIN)/python -m anodec.paper.report

## Control-quality scoreboard: all plants x 3 seeds x the baselines and the paper recipe at the methods'
## default budgets (paper scale for ANODEC: hours on 2 cores; resumable, on Ray): the committed
## benchmarks/control_quality.*. The robust recipe's sweep: benchmarks/robust/summary.md.
QUALITY_OUT ?= benchmarks
bench-quality: $(STAMP)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[sweep,mujoco]'
	$(BIN)/python -m anodec.bench --out $(QUALITY_OUT) --seeds 0 1 2 --methods pi_paper pi_tuned pi_oracle anodec_paper

lab: $(STAMP)
	$(BIN)/jupyter lab notebooks

clean:
	rm -rf build .pytest_cache
