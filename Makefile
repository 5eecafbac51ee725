# .venv is built from the lock: requirements/pip.txt pins the installer, requirements/venv.txt
# every package the project and its dev extra need (transitive ones and the build backend
# included), each with its hashes. It is built anew whenever a lock changes; the project itself
# is reinstalled (without dependencies) whenever pyproject.toml changes.
# `make lock` refreshes both locks from pyproject.toml; `make test-latest` runs the suite on the
# newest releases pyproject.toml allows, in a throw-away venv.
SHELL  := /bin/bash
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
LOCKED := $(VENV)/.locked
STAMP  := $(VENV)/.installed

LOCK     := requirements/venv.txt
PIP_LOCK := requirements/pip.txt

# Only `make lock` uses pip-tools, from a throw-away venv (its own click and packaging would
# otherwise shift the pins in .venv). LOCK_ARGS= keeps the current pins where they still fit;
# LOCK_ARGS='--upgrade-package numpy' moves one package.
PIP_TOOLS := pip-tools==7.7.0
LOCK_ARGS ?= --upgrade
COMPILE   := --quiet --generate-hashes --allow-unsafe --no-emit-index-url --no-emit-find-links \
             --no-emit-trusted-host --strip-extras

# What `make test` and `make test-latest` leave beside pytest's own output: $(1) is the directory.
PYTEST_REPORTS = --junitxml=$(1)/junit.xml --durations=25
DURATIONS      = awk '/slowest .* durations/ {p = 1; print; next} p && /^[0-9.]+s +(setup|call|teardown) / {print; next} p {exit}' \
                 $(1)/test-log.txt > $(1)/test-durations.txt

.PHONY: venv demo test test-latest lint lock bench clean table2-search bench-test-search discrepancy-cases campaign-nightly tune

venv: $(STAMP)

$(LOCKED): $(LOCK) $(PIP_LOCK)
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes --no-deps -r $(PIP_LOCK)
	$(PY) -m pip install --quiet --require-hashes -r $(LOCK)
	@touch $(LOCKED)

$(STAMP): $(LOCKED) pyproject.toml
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m pip check
	@touch $(STAMP)

demo: $(STAMP)
	$(PY) -m tools.cli demo --out out/demo

# the whole discrepancy case set on both test generators (tests/tools/discrepancy/case_set.py);
# CI runs its representative subset (tests/tools/discrepancy/test_case_set.py)
discrepancy-cases: $(STAMP)
	@mkdir -p out
	$(PY) tests/tools/discrepancy/case_set.py --out out/discrepancy-cases.json

lint: $(STAMP)
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check .

test: $(STAMP) lint
	@mkdir -p out
	set -o pipefail; $(PY) -m pytest -q $(call PYTEST_REPORTS,out) 2>&1 | tee out/test-log.txt; \
	rc=$$?; $(call DURATIONS,out); exit $$rc

test-latest: c-lib
	@rm -rf out/latest && mkdir -p out/latest
	set -o pipefail; tmp=$$(mktemp -d) && trap 'rm -rf "$$tmp"' EXIT && \
	$(PYTHON) -m venv "$$tmp/venv" && \
	"$$tmp/venv/bin/python" -m pip install --quiet --upgrade pip setuptools wheel && \
	"$$tmp/venv/bin/python" -m pip install --quiet -e '.[dev]' && \
	"$$tmp/venv/bin/python" -m pip freeze --exclude-editable > out/latest/pip-freeze.txt && \
	echo "test-latest resolved (out/latest/pip-freeze.txt):" && cat out/latest/pip-freeze.txt && \
	"$$tmp/venv/bin/lint-imports" && "$$tmp/venv/bin/ruff" check . && \
	"$$tmp/venv/bin/python" -m pytest -q $(call PYTEST_REPORTS,out/latest) 2>&1 | tee out/latest/test-log.txt; \
	rc=$$?; $(call DURATIONS,out/latest); exit $$rc

lock:
	set -e; tmp=$$(mktemp -d) && trap 'rm -rf "$$tmp"' EXIT; \
	$(PYTHON) -m venv "$$tmp"; \
	"$$tmp/bin/python" -m pip install --quiet '$(PIP_TOOLS)'; \
	"$$tmp/bin/pip-compile" $(COMPILE) $(LOCK_ARGS) --output-file $(PIP_LOCK) requirements/pip.in; \
	"$$tmp/bin/pip-compile" $(COMPILE) $(LOCK_ARGS) --all-build-deps --extra dev \
	    --output-file $(LOCK) pyproject.toml

bench: $(STAMP) c-lib
	EHA_FW_CC="$(CC_FW)" EHA_FW_CFLAGS="$(FW_CFLAGS)" $(PY) -m tools.perf --out out/bench.json

# The search over the paper's readings of Table 2 (docs/table2.md): calibrations under every
# reading, one factor at a time and the pairs, then an optimiser for any figure no reading
# reaches. Tens of minutes on 2 cores; writes the committed tools/data/table2_search.json and
# the docs/table2/*.png plots. `make test` only recomputes a few rows of that file.
TABLE2_WORKERS ?= 2
table2-search: $(STAMP)
	$(PY) -m tools.table2_search --workers $(TABLE2_WORKERS) --max-nfev 15 --popsize 8 --maxiter 30 \
	    --out tools/data/table2_search.json --plots docs/table2

# The same search over the readings of the paper's bench test (docs/bench-test.md): where the
# sine enters, the rig's sprung mass, controller or fixed resistance, the RMS window and the
# accelerometer's band. About 28 min on a loaded 2-core machine; writes the committed tools/data/bench_search.json.
BENCH_WORKERS ?= 2
bench-test-search: $(STAMP)
	$(PY) -m tools.paper.bench_test_search --workers $(BENCH_WORKERS) --max-nfev 12 --popsize 6 --maxiter 15 \
	    --out tools/data/bench_search.json

# The tuning study of the semi-active law (docs/tuning.md): the passive curve beside the LQG
# front on paired 60 s class C roads at 10, 20 and 30 m/s, the firmware in process on
# TUNE_WORKERS Dask workers; 17 min measured on the shared 2-core machine. Writes the committed tools/data/tune.json
# and docs/tuning/front.png; `make test` recomputes a few of its points only.
TUNE_WORKERS ?= 2
tune: $(STAMP)
	$(PY) -m tools.cli tune --workers $(TUNE_WORKERS) --json tools/data/tune.json --plot docs/tuning/front.png

# The nightly scenario campaign (campaigns/nightly.toml, docs/workflows.md#scenario-campaigns):
# 2448 scenarios on a LocalCluster of CAMPAIGN_WORKERS processes, by hand, never in `make test`
# (which runs campaigns/ci.toml). Started again after a stop, it runs only what is missing.
CAMPAIGN_WORKERS ?= 2
campaign-nightly: $(STAMP) c-lib
	$(PY) -m tools.cli campaign campaigns/nightly.toml --out out/campaign/nightly --workers $(CAMPAIGN_WORKERS)

clean:
	rm -rf $(VENV) out .pytest_cache

# The C build of the firmware (firmware_c/, docs/firmware-arithmetic.md): a shared library for
# the ctypes binding and the replay program under -fsanitize=address,undefined, both with the
# strict flags. `make test` builds them when gcc is there (their tests skip without it, and fail
# instead where EHA_REQUIRE_GCC=1, as in .ci/run);
# `make c-check` runs the full checks (coverage, MC/DC, analyzers, ARM sizes, the PIL replay on
# the Cortex-M4F image) into out/c_check.json.
.PHONY: c-lib c-lib-no-gcc c-check c-clean
CC_FW      ?= gcc
FW_CFLAGS  := -std=c99 -pedantic -Wall -Wextra -Wconversion -Wdouble-promotion -Wshadow -Werror -ffp-contract=off
FW_SRC     := firmware_c/eha_controller.c
FW_DEPS    := $(FW_SRC) firmware_c/eha_controller.h firmware_c/eha_firmware.h
FW_LIB     := firmware_c/build/libeha_fw.so
FW_ASAN    := firmware_c/build/eha_replay_asan
HAVE_CC_FW := $(shell command -v $(CC_FW) 2>/dev/null)

test: c-lib

clean: c-clean

c-lib: $(if $(HAVE_CC_FW),$(FW_LIB) $(FW_ASAN),c-lib-no-gcc)

c-lib-no-gcc:
	@echo "c-lib: $(CC_FW) not found (Debian package gcc): firmware_c is not built, its tests skip"

$(FW_LIB): $(FW_DEPS)
	@mkdir -p $(@D)
	$(CC_FW) $(FW_CFLAGS) -O2 -fPIC -shared -o $@ $(FW_SRC)

$(FW_ASAN): $(FW_DEPS) firmware_c/host/eha_replay.c
	@mkdir -p $(@D)
	$(CC_FW) $(FW_CFLAGS) -D_POSIX_C_SOURCE=199309L -O1 -g -fno-omit-frame-pointer \
	  -fsanitize=address,undefined -fno-sanitize-recover=all -o $@ $(FW_SRC) firmware_c/host/eha_replay.c

# c-check installs what it needs from Debian first (.ci/debian/c-check), then builds c-lib and
# the PIL image in a second make, which sees the compilers installed by the first step.
c-check: debian-c-check $(STAMP)
	$(MAKE) --no-print-directory c-lib pil
	$(PY) -m tools.c_check --cc "$(CC_FW)" --cflags "$(FW_CFLAGS)" --out out/c_check.json

# The Debian packages of a target (.ci/debian/TARGET), installed where missing by
# .ci/install-debian (which names what is missing and fails where it cannot install).
# `make debian-test` is what `make test` needs (.ci/run calls the script for it).
.PHONY: debian-test debian-c-check
debian-test debian-c-check:
	.ci/install-debian $(@:debian-%=%)

c-clean:
	rm -rf firmware_c/build

# The Cortex-M4F image of the tick for QEMU's mps2-an386 board (firmware_c/pil, docs/firmware.md
# "Processor in the loop"): eha_controller.c and its generated header with the same strict flags,
# beside the image's own startup code, UART driver and linker script, -nostdlib (libgcc only).
# PIL_IMAGE is the raw flash image QEMU boots and whose SHA-256 is the build id; PIL_ELF its
# symbols. `make test` builds it when arm-none-eabi-gcc is there (the short PIL replay skips
# without it, and fails instead where EHA_REQUIRE_PIL=1, as in .ci/run); `make c-check` runs
# every vector and the long back-to-back stream on it. A campaign builds one image per designed
# parameter set by this rule (FW_SRC, FW_DEPS, PIL_ELF and PIL_IMAGE set on the command line).
.PHONY: pil pil-no-gcc
PIL_CC      ?= arm-none-eabi-gcc
PIL_OBJCOPY ?= arm-none-eabi-objcopy
PIL_TARGET  := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
PIL_OPT     := -O2
PIL_FLAGS   := -ffreestanding -fno-unwind-tables -fno-asynchronous-unwind-tables -ffunction-sections -fdata-sections
PIL_SRC     := firmware_c/pil/startup.c firmware_c/pil/pil_main.c firmware_c/pil/mem.c
PIL_LD      := firmware_c/pil/mps2_an386.ld
PIL_ELF     := firmware_c/build/pil/eha_pil.elf
PIL_IMAGE   := firmware_c/build/pil/eha_pil.bin
HAVE_PIL_CC := $(shell command -v $(PIL_CC) 2>/dev/null)

test: pil

pil: $(if $(HAVE_PIL_CC),$(PIL_IMAGE),pil-no-gcc)

pil-no-gcc:
	@echo "pil: $(PIL_CC) not found (Debian package gcc-arm-none-eabi): the Cortex-M4F image is not built, its tests skip"

$(PIL_ELF): $(FW_DEPS) $(PIL_SRC) firmware_c/pil/pil.h $(PIL_LD)
	@mkdir -p $(@D)
	$(PIL_CC) $(FW_CFLAGS) $(PIL_TARGET) $(PIL_OPT) $(PIL_FLAGS) -I$(dir $(FW_SRC)) -Ifirmware_c/pil \
	  -nostdlib -T $(PIL_LD) -Wl,--gc-sections -Wl,-Map=$(@:.elf=.map) -o $@ $(FW_SRC) $(PIL_SRC) -lgcc

$(PIL_IMAGE): $(PIL_ELF)
	@mkdir -p $(@D)
	$(PIL_OBJCOPY) -O binary $< $@
