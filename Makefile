# ipin-loc: the two commands a newcomer needs are `make demo` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.ipin-loc-setup
PKGS := ros2_ws/src/ipin_loc_msgs_py ros2_ws/src/ipin_loc_nodes
DATA ?=
PYTEST_ARGS ?=

.PHONY: setup demo test bench clean bytecode

# Bytecode: this machine sets PYTHONDONTWRITEBYTECODE=1, so Python never caches what it
# compiles and every node process would compile the project's modules again at every start.
# `make setup` compiles the venv and the project once (compileall writes the .pyc files
# whatever that variable says; Python still reads them); demo, test and bench refresh the
# project's own, in case a source changed.
setup: $(STAMP) bytecode

bytecode: $(STAMP)
	@$(PY) -m compileall -q -j 0 $(PKGS)

$(STAMP): requirements.txt ros2_ws/src/ipin_loc_msgs_py/setup.py ros2_ws/src/ipin_loc_nodes/setup.py
	@echo '[setup] creating $(VENV) and installing pinned dependencies (first run: ~1 min)'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	@$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation \
		$(foreach p,$(PKGS),-e $(p))
	@# pip compiled what it installed; this catches the rest. A few files of torch's own tests
	@# are in a newer Python's syntax and cannot compile (nor be imported): not an error.
	@$(PY) -m compileall -q -j 0 $(VENV)/lib >/dev/null || true
	@touch $(STAMP)
	@echo '[setup] done'

demo: setup
	@$(VENV)/bin/ipin-loc demo $(if $(DATA),--data $(DATA),)

test: setup
	@$(VENV)/bin/ruff check .
	@$(PY) -m pytest -q tests $(PYTEST_ARGS)

bench: setup
	@$(PY) benchmarks/run_benchmarks.py $(if $(DATA),--data $(DATA),)

clean:
	rm -rf $(VENV) out demo_out .pytest_cache
