# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo demo-calibration test install bench soak clean

$(STAMP): pyproject.toml
	@command -v chromium >/dev/null || command -v chromium-browser >/dev/null || \
		{ echo "installing Debian's chromium (the console's browser tests)"; \
		  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
		echo "warning: could not install chromium; the console's browser test will fail"
	@command -v ip >/dev/null || \
		{ echo "installing iproute2 (the network namespaces of the tests across hosts)"; \
		  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2 >/dev/null; } || \
		echo "warning: could not install iproute2; the tests across hosts will be skipped"
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,pylon]'
	@echo "compiling the estimator's and the separator's kernels (once; numba caches them)"
	$(BIN)/python -m lightstage.nodes.roughness.fused
	$(BIN)/python -m lightstage.nodes.separator.fused
	@touch $(STAMP)

install: $(STAMP)

## the main job: a simulated capture, end to end, on embedded defaults
demo: $(STAMP)
	$(BIN)/lightstage demo

## the whole rig calibration on a simulated perturbed rig (~5.5 minutes on 2 cores)
demo-calibration: $(STAMP)
	$(BIN)/lightstage demo calibration

## the default test suite (~7-10 minutes on 2 cores): two workers (most tests wait on processes, not the CPU),
## each test file on one of them (a file's module fixtures, its network namespaces)
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

## benchmarks (each prints one JSON line last)
bench: $(STAMP)
	$(BIN)/python -m lightstage.tools.bench.transport

## long soaks, not part of `make test`
soak: $(STAMP)
	$(BIN)/python -m pytest -q -m soak --run-soak

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
