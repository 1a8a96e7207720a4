# Two commands do everything (see README): `make repro` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: setup repro test test-all params sweep clean-venv

$(BIN)/.installed: requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -r requirements.txt
	touch $@

setup: $(BIN)/.installed  ## create .venv with the pinned dependencies

repro: setup  ## run the whole ablation on the embedded synthetic sequence
	@# byte-compile the project's code once: each of the 34 stages is a new Python process,
	@# and where PYTHONDONTWRITEBYTECODE is set each would compile it again (0.3-0.4 s a stage)
	$(BIN)/python -m compileall -q drivesfm stages
	@# a failed run leaves the last complete run's report and metrics: say whether they are current
	dvc repro || { $(BIN)/python -m drivesfm.provenance; exit 1; }

test: setup  ## the test suite CI runs (slow tests excluded), one file per worker on 2 processes
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

test-all: setup  ## include tests marked slow
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "slow or not slow"

params: setup  ## rewrite params.yaml from conf/ (what `dvc exp run` does) after editing conf/
	$(BIN)/python -m drivesfm.params

sweep: setup  ## markdown table + ATE-vs-K plot of the experiments in the workspace
	$(BIN)/python -m drivesfm.sweep

clean-venv:
	rm -rf $(VENV)
