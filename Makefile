# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV ?= .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.pdmp-installed
# CPU build of torch (lies on this machine's disk). GPU users: see README "CUDA".
TORCH_SPEC ?= torch==2.13.0
PYTEST_ARGS ?=

.PHONY: setup demo test test-fast lint faults-full bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip setuptools wheel
	$(VPY) -m pip install -q $(TORCH_SPEC)  # unquoted: TORCH_SPEC may carry --index-url (README "CUDA")
	$(VPY) -m pip install -q -e ".[dev]"
	# example-robot-data-loaders 5.0.0 pins example-robot-data==5.0.0 but works with the 6.0.0 data
	# (which ships the Jaco 2 / kinova model): install it without its pins.
	$(VPY) -m pip install -q --no-deps example-robot-data-loaders==5.0.0
	touch $(STAMP)

demo: setup
	$(VENV)/bin/pdmp demo

test: setup
	$(VPY) -m pytest $(PYTEST_ARGS)

test-fast: setup
	$(VPY) -m pytest -m "not slow and not integration and not faults" $(PYTEST_ARGS)

lint: setup
	$(VENV)/bin/ruff check shared services tests

faults-full: setup
	PDMP_FAULTS_FULL=1 $(VPY) -m pytest -m faults $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
