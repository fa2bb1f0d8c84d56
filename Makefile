# The two commands a user needs: `make demo` and `make test`. Both create .venv when missing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Headless Chromium for the MLflow UI test (tests/pipeline/test_mlflow_server.py), from Debian.
CHROMIUM_STAMP := $(VENV)/.chromium
APT := DEBIAN_FRONTEND=noninteractive timeout 300 apt-get
# pytest-xdist workers for `make test` / `make test-fast`: one runs every Ray test (the group
# tests/conftest.py forms), the other the rest; 0 runs everything in one process.
TEST_WORKERS ?= 2
PYTEST := $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

.PHONY: demo test test-fast lint bench clean-demo

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch/torchvision first, as the pair that imports together here (docs/DESIGN.md "Installing").
	$(PY) -m pip install --quiet "torch==2.14.1" "torchvision==0.29.1"
	$(PY) -m pip install --quiet -e ".[dev,real,server]"
	# nuscenes-devkit 1.2.0 pins numpy<2, which would downgrade numpy under pandas and
	# ml-dtypes; it runs on numpy 2 (tests/pipeline/test_nuscenes.py), so install it alone.
	$(PY) -m pip install --quiet --no-deps "nuscenes-devkit==1.2.0"
	touch $(STAMP)

# Installed here, not inside a test's timeout: only where it is missing and this user may install
# it (root with apt-get); otherwise the UI test is skipped and says why. The stamp marks an
# install that worked, so a failed one is tried again by the next `make test`.
$(CHROMIUM_STAMP): $(STAMP)
	@if command -v chromium >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing chromium (apt-get) for the MLflow UI test"; \
	  $(APT) install -y --no-install-recommends chromium </dev/null >/dev/null || \
	  { $(APT) update </dev/null >/dev/null && $(APT) install -y --no-install-recommends chromium </dev/null >/dev/null; } || \
	  echo "chromium could not be installed: the MLflow UI test will be skipped"; \
	else echo "chromium is missing and installing it needs root and apt-get: the MLflow UI test will be skipped"; fi
	@if command -v chromium >/dev/null; then touch $@; fi

demo: $(STAMP)
	$(VENV)/bin/dasp quickstart

test: $(STAMP) $(CHROMIUM_STAMP)
	$(PYTEST)

test-fast: $(STAMP)
	$(PYTEST) -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check dasp pipeline jobs tests benchmarks

bench: $(STAMP)
	$(PY) benchmarks/bench_method.py
	$(PY) benchmarks/bench_data.py
	$(PY) benchmarks/bench_train.py
	$(PY) benchmarks/bench_teacher.py
	$(PY) benchmarks/bench_tune.py

clean-demo:
	rm -rf demo_runs
