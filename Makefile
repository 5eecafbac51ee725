# Every target builds .venv from pyproject.toml when it is missing or older than pyproject.toml.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: venv demo test lint bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(PY) -m tools.cli demo --out out/demo

lint: $(STAMP)
	$(VENV)/bin/lint-imports

test: $(STAMP) lint
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m tools.bench --out out/bench.json

clean:
	rm -rf $(VENV) out .pytest_cache

# The C build of the firmware (firmware_c/, docs/firmware-arithmetic.md): a shared library for
# the ctypes binding and the replay program under -fsanitize=address,undefined, both with the
# strict flags. `make test` builds them when gcc is there (their tests skip without it);
# `make c-check` runs the full checks (coverage, analyzers, ARM sizes) into out/c_check.json.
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

c-check: $(STAMP) c-lib
	$(PY) -m tools.c_check --cc "$(CC_FW)" --cflags "$(FW_CFLAGS)" --out out/c_check.json

c-clean:
	rm -rf firmware_c/build
