# Two commands: `make run` (the main job) and `make test` (the whole suite).
# Each bootstraps .venv from a fresh clone with only Python 3.11 and make.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench sysdeps docs clean pyc

$(STAMP): pyproject.toml
	@command -v $(PY) >/dev/null || { echo "python3.11 is required"; exit 2; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	$(BIN)/python -m quadmj.flight.warm
	touch $(STAMP)

# Debian packages the browser and rendering tests need (and gcc, which builds quadmj plan --codegen's C sources in
# their test; cmake comes from PyPI with cvxpygen; the Arm toolchain, newlib and QEMU, which build quadmj export c's
# step for the Cortex-M4F and run it on an emulated STM32F405 in tests/integration/test_export.py); installed only
# when absent.
sysdeps:
	@need=""; \
	command -v chromium >/dev/null || need="$$need chromium"; \
	[ -e /usr/lib/x86_64-linux-gnu/libOSMesa.so.8 ] || [ -e /usr/lib/aarch64-linux-gnu/libOSMesa.so.8 ] || need="$$need libosmesa6"; \
	[ -e /usr/lib/x86_64-linux-gnu/libEGL.so.1 ] || [ -e /usr/lib/aarch64-linux-gnu/libEGL.so.1 ] || need="$$need libegl1 libgl1"; \
	command -v ffmpeg >/dev/null || need="$$need ffmpeg"; \
	command -v gcc >/dev/null || need="$$need gcc"; \
	command -v arm-none-eabi-gcc >/dev/null || need="$$need gcc-arm-none-eabi"; \
	[ -e /usr/lib/arm-none-eabi/lib/librdimon.a ] || need="$$need libnewlib-arm-none-eabi"; \
	command -v qemu-system-arm >/dev/null || need="$$need qemu-system-arm"; \
	if [ -n "$$need" ]; then \
	  echo "installing Debian packages:$$need"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$need >/dev/null; \
	fi

# The package's byte-code, written ahead: where PYTHONDONTWRITEBYTECODE is set (CI hosts set it) no import writes
# it, and every command would compile quadmj's modules from source again (0.2-0.4 s of CPU at each start).
pyc: $(STAMP)
	@$(BIN)/python -m compileall -q quadmj viz

run: $(STAMP) pyc
	$(BIN)/quadmj fly helix-a --viewer viser

# The suite on both cores (pytest-xdist; worksteal: a worker that runs out takes half of the other's queue).
test: $(STAMP) sysdeps pyc
	$(BIN)/ruff check quadmj viz tests
	MUJOCO_GL=egl $(BIN)/python -m pytest -q -p no:cacheprovider -n 2 --dist worksteal
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict -d site

bench: $(STAMP)
	$(BIN)/quadmj bench

# The docs site into site/: the reference pages regenerated from the code first (docs/gen_ref.py), then a strict
# build (a broken link or reference fails). make test runs the strict build too.
docs: $(STAMP)
	$(BIN)/python docs/gen_ref.py
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict -d site

lint: $(STAMP)
	$(BIN)/ruff check quadmj viz tests

clean:
	rm -rf $(VENV) build *.egg-info site
