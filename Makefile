# The two commands of the README. Each sets up .venv when needed (the versions constraints.txt pins, within
# pyproject.toml's ranges), builds the FMUs into dist/fmus/, then runs the default scenario or the test suite.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
CONSTRAINTS := constraints.txt
EXTRAS := test,tune,dask,libcosim,ecos
# The second interpreter of `make test`: Python 3.10 with pyproject.toml's lower bounds (constraints.txt
# pins them for 3.10), the quick tier and a scenario run on the FMUs of dist/fmus/
PYTHON_LOW ?= $(or $(wildcard $(shell pyenv root 2>/dev/null)/versions/3.10.*/bin/python3.10),python3.10)
VENV_LOW := .venv-py310
STAMP_LOW := $(VENV_LOW)/.installed-stamp
FMU_SOURCES := $(shell find fmus fmubuild -name '*.py' -o -name '*.c' -o -name '*.h' | grep -v __pycache__)
SCENARIO ?= ch2-p2p-sdcarc
RUNTIME_STAMP := build/runtime/.stamp

.PHONY: run test test-py310 setup fmus runtime debian11 amp ecos reports clean bench-cold

run: fmus
	$(BIN)/orchestrate run $(SCENARIO)

test: fmus amp ecos debian11
	$(BIN)/pytest -q
	@if command -v $(PYTHON_LOW) >/dev/null 2>&1; then $(MAKE) --no-print-directory test-py310; \
	else echo "warning: no Python 3.10 ($(PYTHON_LOW) not found): the tier at pyproject.toml's lower bounds is skipped; set PYTHON_LOW=/path/to/python3.10"; fi

# the quick tier (no FMU built or loaded by the tests) on 3.10, then one scenario on the FMUs, read back
test-py310: $(STAMP_LOW) fmus
	$(VENV_LOW)/bin/pytest -q -m "not fmu" -p no:cacheprovider
	SARC_FMU_DIR=$(CURDIR)/dist/fmus $(VENV_LOW)/bin/orchestrate run ch2-p2p-pid --stop-time 2 --out runs/py310
	$(VENV_LOW)/bin/python -c "import json; m = json.load(open('runs/py310/metrics.json')); assert m['steps'] == 5000, m; print('py310: ch2-p2p-pid eM =', m['eM_um'], 'um')"

setup: $(STAMP)

$(STAMP): pyproject.toml $(CONSTRAINTS)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q -c $(CONSTRAINTS) --upgrade pip
	$(BIN)/python -m pip install -q -c $(CONSTRAINTS) -e '.[$(EXTRAS)]'
	touch $(STAMP)

# the same checkout, editable; libcosimpy and ecospy are left out (their tests are FMU-level)
$(STAMP_LOW): pyproject.toml $(CONSTRAINTS)
	test -x $(VENV_LOW)/bin/python || $(PYTHON_LOW) -m venv $(VENV_LOW)
	$(VENV_LOW)/bin/python -m pip install -q -c $(CONSTRAINTS) --upgrade pip
	$(VENV_LOW)/bin/python -m pip install -q -c $(CONSTRAINTS) -e '.[test,tune,dask]'
	touch $(STAMP_LOW)

fmus: dist/fmus/.stamp

dist/fmus/.stamp: $(STAMP) $(FMU_SOURCES) $(RUNTIME_STAMP)
	$(BIN)/orchestrate build
	touch $@

# The Python runtime the FMUs carry for hosts without Python: CPython 3.11 built from Debian's python3.11
# source package by zig's clang for glibc 2.28 (fmubuild/runtime.py), cached in build/runtime/ and rebuilt
# only when its recipe or compiler changes (docs/decisions.md has the build time). Where that fails (no
# apt), the FMUs are built without it and run in Python hosts only (a warning says so).
runtime: $(RUNTIME_STAMP)

$(RUNTIME_STAMP): fmubuild/runtime.py fmubuild/toolchain.py pyproject.toml | $(STAMP)
	mkdir -p build/runtime
	nice -n 10 $(BIN)/python -m fmubuild.runtime build || echo "warning: FMUs built without a Python runtime run in Python hosts only; see build/runtime/build.log; retry: rm -f $@ && make runtime"
	touch $@

# A Debian 11 root file system (glibc 2.31, GCC 10's libstdc++, no Python) for tests/launcher/test_floor.py, which
# runs the FMUs there in a C host: `debootstrap --variant=minbase bullseye` into build/debian11/root/, from
# the Debian archive of this machine's apt sources (debootstrap is installed when missing; we are root).
# Where that fails, those tests say what is missing.
DEBIAN11_STAMP := build/debian11/.stamp
debian11: $(DEBIAN11_STAMP)

$(DEBIAN11_STAMP): | $(STAMP)
	command -v debootstrap >/dev/null || apt-get install -y -q debootstrap >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -q debootstrap >/dev/null; } || true
	nice -n 10 $(BIN)/python -m fmubuild.runtime debootstrap --suite bullseye --root build/debian11/root || echo "warning: no Debian 11 root; the tests in it are skipped; retry: rm -f $@ && make debian11"
	touch $@

# The library ecos (PyPI ecospy) links beyond the C/C++ runtime, libtbb.so.12: Debian's libtbb12, fetched
# with `apt-get download` and unpacked with `dpkg-deb -x` into build/ecos/ (nothing installed on the system),
# loaded from there by orchestrate.ecos. Where that fails, --engine ecos and its tests say what is missing.
ECOS_STAMP := build/ecos/.stamp
ecos: $(ECOS_STAMP)

$(ECOS_STAMP): $(STAMP) orchestrate/ecos.py
	mkdir -p build/ecos
	$(BIN)/python -m orchestrate.ecos fetch || echo "warning: ecos cannot load without libtbb.so.12; retry: rm -f $@ && make ecos"
	touch $@

# Cold instantiate (unzip + load + instantiate + initialize) of every FMU in a C host and under fmpy
bench-cold: fmus
	$(BIN)/python benchmarks/cold_instantiate.py

# Third-party native amplifier FMUs (qfmu pins old numpy/scipy, hence its own venv)
QFMU_VENV := .venv-qfmu
amp: dist/fmus/CurrentAmp.fmu dist/fmus/CoilAmp.fmu

$(QFMU_VENV)/.installed-stamp:
	test -x $(QFMU_VENV)/bin/python || $(PYTHON) -m venv $(QFMU_VENV)
	$(QFMU_VENV)/bin/python -m pip install -q qfmu==0.2.9
	touch $@

dist/fmus/CurrentAmp.fmu: $(QFMU_VENV)/.installed-stamp tools/current_amp.py
	$(QFMU_VENV)/bin/python tools/current_amp.py --dest $@

dist/fmus/CoilAmp.fmu: $(QFMU_VENV)/.installed-stamp tools/current_amp.py
	$(QFMU_VENV)/bin/python tools/current_amp.py --model coil --dest $@

clean:
	rm -rf dist runs

# The committed chapter reports (docs/reports/): regenerated by the commands, never edited by hand.
reports: fmus
	for ch in ch2 ch3 ch4 ch5; do $(BIN)/orchestrate report $$ch --out docs/reports/$$ch || exit 1; done
