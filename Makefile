# Two commands for a newcomer: `make demo` and `make test`. Both create .venv (Python 3.12) when missing.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export HF_HUB_DISABLE_TELEMETRY := 1
PYTEST_ARGS ?=
# Two pytest-xdist workers, one test module at a time each (module-scoped fixtures such as the quick study
# run once), longest modules first (tests/conftest.py). Two because the target is a 2-core machine and
# much of the suite waits on subprocesses; PYTEST_WORKERS=0 runs it in one process, =auto one per core.
PYTEST_WORKERS ?= 2
PYTEST_XDIST := -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder

.PHONY: venv demo test test-smoke test-slow bench lint clean

# The installer: uv by default (the same packages as pip resolves here, installed in 1.5 min against pip's
# 4.7 min on the 2-core VM, 2026-12-17: parallel downloads of the 3 GB torch build). uv reads no pip.conf:
# behind a private index, set UV_INDEX_URL, or install with pip: `make test INSTALLER=pip`.
INSTALLER ?= uv
# uv, unlike pip, writes no bytecode at install, and where PYTHONDONTWRITEBYTECODE is set (as on the
# development VM) no process writes any later: every interpreter the tests start then compiles
# torch, LeRobot and the rest from source again (47 CPU-s to import them, against 16 with bytecode; 2-core
# VM, 2026-12-18). So the install compiles what a LeRobot process imports (the fork server's preload, the
# plugin, the commands), once: ~4300 modules, ~52 s, against 163 CPU-s for all 18k files of the venv
# (uv's --compile-bytecode). Modules imported only by a few tests stay lazily compiled.
PRECOMPILE = PYTHONDONTWRITEBYTECODE= $(PY) -c "import importlib, lerobot_normals.launch as launch; \
	[importlib.import_module(m) for m in (*launch.PRELOAD, 'lerobot_policy_normals', 'lerobot_normals.scripts.cli', \
	'lerobot.scripts.lerobot_train', 'lerobot.scripts.lerobot_eval', 'lerobot.scripts.lerobot_record', \
	'mujoco', 'cv2', 'kornia', 'pytest', 'xdist')]"

$(PY):
	@PY312=$$(tools/find-python3.12) && echo "creating $(VENV) with $$PY312" && "$$PY312" -m venv $(VENV)
	$(PY) -m pip install --upgrade pip setuptools wheel $(if $(filter uv,$(INSTALLER)),uv)

$(STAMP): $(PY) pyproject.toml
ifeq ($(INSTALLER),uv)
	@test -x $(VENV)/bin/uv || $(PY) -m pip install uv  # a venv made before uv, or with INSTALLER=pip
	$(VENV)/bin/uv pip install --python $(PY) -e '.[dev]'
	$(PRECOMPILE)
else
	$(PY) -m pip install -e '.[dev]'
endif
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/lerobot-normals demo

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_XDIST) $(PYTEST_ARGS)

# The end-to-end smoke tests CI runs after `make test` (slow-marked, so not in it): the kitchen study
# (`--preset=kitchen_quick`, ~100 CPU-s), which would take `make test` past its 10 min on the 2-core VM.
SMOKE_TESTS := tests/study/test_study_kitchen_quick.py

test-smoke: $(STAMP)
	RUN_SLOW=1 $(PY) -m pytest -q $(SMOKE_TESTS) $(PYTEST_ARGS)

test-slow: $(STAMP)
	RUN_SLOW=1 $(PY) -m pytest -q $(PYTEST_XDIST) $(PYTEST_ARGS)

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(PY) $$f || exit 1; done

LINT_PATHS := lerobot_normals lerobot_policy_normals tests benchmarks examples

lint: $(STAMP)
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
