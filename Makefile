# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export TI_SKIP_VERSION_CHECK := ON

.PHONY: demo test deps sysdeps bench clean

# Debian packages open3d needs to import (libusb) and to render offscreen (Vulkan, software),
# OpenCascade (the cad extra: libgl1 libx11-6),
# and the headless browser the report.html tests drive (chromium + chromium-driver, selenium).
sysdeps:
	@if ! ldconfig -p | grep -q libusb-1.0.so.0 || ! ldconfig -p | grep -q libvulkan.so.1 \
	    || ! ldconfig -p | grep -q libGL.so.1 || ! ldconfig -p | grep -q libX11.so.6 \
	    || ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && apt-get install -y -qq --no-install-recommends \
	      libusb-1.0-0 libvulkan1 mesa-vulkan-drivers libgl1 libx11-6 libegl1 libgomp1 \
	      chromium chromium-driver fonts-dejavu-core >/dev/null; \
	  else echo "need root or: sudo apt-get install libusb-1.0-0 libgl1 libx11-6 libvulkan1 mesa-vulkan-drivers chromium chromium-driver" >&2; fi; \
	fi

# the package's bytecode, refreshed before each job: with PYTHONDONTWRITEBYTECODE set (as in CI)
# an editable install's modules would otherwise be compiled again in every process (~0.2 s)
BYTECODE := $(BIN)/python -m compileall -q -j 0 cam sim kernels

$(STAMP): pyproject.toml
	$(MAKE) sysdeps
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,cad]'
	$(BIN)/python -m kernels.warm   # Taichi's offline cache: later runs load, not compile
	touch $(STAMP)

deps: $(STAMP)

demo: $(STAMP)
	@$(BYTECODE)
	$(BIN)/dexelmill demo --out out/demo

test: $(STAMP)
	$(MAKE) sysdeps
	@$(BYTECODE)
	$(BIN)/python -m pytest -q --durations=15

bench: $(STAMP)
	@$(BYTECODE)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf out build *.egg-info
