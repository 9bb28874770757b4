# nqcs: two commands do all the set-up and work on a fresh machine.
#   make reproduce   creates .venv, installs nqcs, runs the paper's example into out/reproduce
#   make test        installs the development extras and runs the whole test suite
#   make bench       speed and memory benchmarks, written to out/bench/results.json
#   make fuzz        10,000 fuzzed scenario files, 10,000 fuzzed study files and 2,000 random models in both engines
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out/reproduce

.PHONY: all venv install install-dev reproduce test bench fuzz clean

all: test

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-dev: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed
install-dev: $(VENV)/.installed-dev

reproduce: install
	$(BIN)/nqcs reproduce --out $(OUT)

test: install-dev
	$(BIN)/python -m pytest -q

fuzz: install-dev
	HYPOTHESIS_PROFILE=explore NQCS_FUZZ_EXAMPLES=10000 NQCS_FUZZ_RANDOM=1 NQCS_CONFORMANCE_EXAMPLES=2000 NQCS_CONFORMANCE_RANDOM=1 \
		$(BIN)/python -m pytest -q tests/test_fuzz_scenarios.py tests/test_fuzz_studies.py tests/test_conformance.py

bench: install-dev
	$(BIN)/python benchmarks/bench.py --out out/bench

clean:
	rm -rf out .pytest_cache .hypothesis
