# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-base
TEST_STAMP := $(VENV)/.installed-test

.PHONY: demo test install install-test lint bench clean container-test

# `make demo` (and `make install`) install tde with its run-time dependencies only;
# `make test` adds the test and bench extras and MAVProxy.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e .
	touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[test,bench]'
	# MAVProxy, a real ground station, for the ground-station tests: headless use needs
	# only pyserial; its declared dependencies (vtk, opencv, ~1 GB) are not needed.
	$(BIN)/pip install --quiet --no-deps mavproxy pyserial
	# Debian's chromium and chromedriver for the browser test (tests/viewer/test_browser.py):
	# installed as root when missing; otherwise that test skips and says why.
	command -v chromedriver >/dev/null 2>&1 || [ "$$(id -u)" != 0 ] || \
		DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver || \
		{ apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
		chromium chromium-driver; } || echo "no chromium: the browser test will skip"
	touch $(TEST_STAMP)

install: $(STAMP)

install-test: $(TEST_STAMP)

# `make demo DEMO_ARGS=--view`: also watch it live at http://127.0.0.1:8765 (docs/viewer.md)
demo: $(STAMP)
	$(BIN)/tde demo $(DEMO_ARGS)

# The tests that start no processes, sessions, vehicles or namespaces run on every core
# (pytest-xdist); the rest, which time real processes and links, one at a time after.
PURE := not system and not zenoh and not mavlink and not netns
test: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n auto -m "$(PURE)"
	$(BIN)/python -m pytest -m "not ($(PURE))"

# Build deploy/Containerfile and run the container missions (root and podman; skips
# with one line when they are missing). docs/deployment.md, "Containers".
container-test: $(TEST_STAMP)
	$(BIN)/python -m deploy.container

bench: $(TEST_STAMP)
	$(BIN)/tde bench decoder

lint: $(TEST_STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
