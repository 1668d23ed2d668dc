# make demo / make test / make bench: each creates .venv and installs on first use.
# make bench runs every benchmark once and regenerates the benchmarks/RESULTS.md table.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow test-all bench clean-venv graspnetapi-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,beam,dask]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gsj demo --out runs/demo --readme README.md

# make test: every test not marked slow; make test-slow: the multi-minute end-to-end ones (SIGKILL
# resumes, several processes, reference implementations in their own venvs); CI runs both (test-all).
# pytest exits 5 when a selection collects no test: make fails on it.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup --durations=30 -m "not slow" tests

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup --durations=30 -m slow tests

test-all: test test-slow

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py --write-docs

# graspnetAPI 1.2.11 in its own venv (.venv-graspnetapi), for experiments/graspnetapi-agreement/graspnetapi_agreement.py
# and tests/test_graspnetapi_agreement.py (skipped without it); downloads from PyPI.
graspnetapi-venv:
	bash experiments/graspnetapi-agreement/graspnetapi_venv.sh

clean-venv:
	rm -rf $(VENV)
