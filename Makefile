# The two commands of the README. Each sets up .venv when needed (pinned versions from pyproject.toml),
# builds the FMUs into dist/fmus/, then runs the default scenario or the whole test suite.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
FMU_SOURCES := $(shell find fmus -name '*.py' -not -path '*/__pycache__/*')
SCENARIO ?= ch2-p2p-sdcarc

.PHONY: run test setup fmus amp clean

run: fmus
	$(BIN)/orchestrate run $(SCENARIO)

test: fmus amp
	$(BIN)/pytest -q

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

fmus: dist/fmus/.stamp

dist/fmus/.stamp: $(STAMP) $(FMU_SOURCES)
	$(BIN)/orchestrate build
	touch $@

# Third-party native amplifier FMU (qfmu pins old numpy/scipy, hence its own venv)
QFMU_VENV := .venv-qfmu
amp: dist/fmus/CurrentAmp.fmu

$(QFMU_VENV)/.installed-stamp:
	test -x $(QFMU_VENV)/bin/python || $(PYTHON) -m venv $(QFMU_VENV)
	$(QFMU_VENV)/bin/python -m pip install -q qfmu==0.2.9
	touch $@

dist/fmus/CurrentAmp.fmu: $(QFMU_VENV)/.installed-stamp tools/current_amp.py
	$(QFMU_VENV)/bin/python tools/current_amp.py --dest $@

clean:
	rm -rf dist runs
