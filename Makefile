# Two commands do all the set-up on a fresh Debian machine with Python 3.11:
#   make demo   runs the main job        make test   runs the tests
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out/demo

.PHONY: demo test lint setup clean bench

setup: $(STAMP)

# Python writes the bytecode of what it imports (__pycache__/, ignored by git), so every
# process after the first reads it rather than compiling each module again (D-101)
unexport PYTHONDONTWRITEBYTECODE

# --no-compile: Python compiles what is imported when it is first imported, not all
# of every package at install (half the install's time)
$(STAMP): pyproject.toml constraints.txt tools/ensure_system_deps.sh
	@bash tools/ensure_system_deps.sh
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; install Python 3.11 (apt-get install python3.11 python3.11-venv)"; exit 1; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || { echo "error: could not create a venv; install python3.11-venv"; exit 1; }
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile -c constraints.txt -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/uvms sim grasp --out $(OUT)

# the tests on TEST_WORKERS processes (pytest-xdist), a file's tests on one of them; the
# numba kernels compiled first, once (tools/warm_kernels.py), not by every fresh process
TEST_WORKERS ?= 2
test: $(STAMP)
	$(PY) tools/warm_kernels.py
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=20

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(VENV)/bin/uvms bench sim --json

clean:
	rm -rf $(VENV) out .pytest_cache
