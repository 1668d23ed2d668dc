# make demo / make test / make bench: each creates .venv and installs on first use.
# make bench runs every benchmark once and regenerates the benchmarks/RESULTS.md table.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean-venv graspnetapi-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,beam,dask]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gsj demo --out runs/demo --readme README.md

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup --durations=30 tests

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py --write-docs

# graspnetAPI 1.2.11 in its own venv (.venv-graspnetapi), for experiments/graspnetapi-agreement/graspnetapi_agreement.py
# and tests/test_graspnetapi_agreement.py (skipped without it); downloads from PyPI.
graspnetapi-venv:
	bash experiments/graspnetapi-agreement/graspnetapi_venv.sh

clean-venv:
	rm -rf $(VENV)
