# The front door: `make run` and `make test` set up .venv when it is missing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: venv run test docs-check lint format bench bench-tables clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -e ".[dev,tensorboard,ray,deploy,datasets,video,tasks]"
	@touch $(STAMP)

venv: $(STAMP)

## the best measured GAAC on MountainCarContinuous-v0 (preset mcc-model); the paper's exact
## settings: .venv/bin/gaac run --preset mcc-paper
run: venv
	$(VENV)/bin/gaac run --preset mcc-model
	@echo "the paper's exact method: $(VENV)/bin/gaac run --preset mcc-paper (-22.7 a = mu over 5 seeds here; most episodes fail)"

## the whole test suite (tiny budgets; a few minutes on 2 cores)
test: venv
	$(PY) -m pytest

## every command, link and name on README.md and docs/*.md, on tiny budgets (under a minute;
## also part of 'make test'; its rules: docs/README.md)
docs-check: venv
	$(PY) -m pytest -q tests/test_docs.py

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: venv
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

## one benchmark study (minutes to hours; cached in benchmarks/cache/, rows and page in
## benchmarks/results/STUDY.json|md): make bench STUDY=speed [ARGS="--seeds 0-1 --workers 2"]
STUDY ?= speed
bench: venv
	$(PY) benchmarks/run.py $(STUDY) $(ARGS)

## every study's page rewritten from its stored rows (seconds; nothing runs)
bench-tables: venv
	for s in $(basename $(notdir $(wildcard benchmarks/results/*.json))); do $(PY) benchmarks/run.py $$s --tables-only > /dev/null || exit 1; done

clean:
	rm -rf runs .pytest_cache
