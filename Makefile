# Quick start: `make demo` (the project's main job), `make test` (lint + the suite), `make docs`.
# Both create .venv and install the project with everything it needs on first use.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl

.PHONY: demo paper figures test test-slow lint format bench report docs install install-mjlab test-mjlab clean

$(STAMP): pyproject.toml constraints-dev.txt
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -c constraints-dev.txt -e ".[envs,video,train,ray,dev,docs]"
	touch $(STAMP)

install: $(STAMP)

# mjlab (MuJoCo Warp) in its own venv: it pins mujoco~=3.11 and brings a large stack.
MJVENV  ?= .venv-mjlab
MJPY    := $(MJVENV)/bin/python
MJSTAMP := $(MJVENV)/.installed-stamp

$(MJSTAMP): pyproject.toml constraints-dev.txt
	test -x $(MJPY) || python3 -m venv $(MJVENV)
	$(MJPY) -m pip install --upgrade pip
	$(MJPY) -m pip install -c constraints-dev.txt -e ".[mjlab,rsl_rl,envs,dev]"
	touch $(MJSTAMP)

install-mjlab: $(MJSTAMP)

# The mjlab action terms and monitor on CPU worlds (tests/mjlab; the first Warp compile takes
# about a minute and is cached) and rsl_rl PPO on the batched torch reach task (tests/rsl_rl).
test-mjlab: $(MJSTAMP)
	$(MJPY) -m pytest tests/mjlab tests/rsl_rl ; rc=$$?; if [ $$rc -eq 5 ]; then echo "pytest: no tests collected"; exit 0; fi; exit $$rc

# The main job: PPO on PlanarReach with the four shields (none, naive, nominal, robust).
demo: $(STAMP)
	$(PY) -m safe_joint_env.train compare --preset quick --out runs/quick

# The paper's single-joint and Baxter tests: violations per method.
paper: $(STAMP)
	$(PY) -m safe_joint_env.demo

# Every figure and table of the paper, into results/paper.
figures: $(STAMP)
	$(PY) -m safe_joint_env.reproduce --out results/paper

# The suite without the tests marked slow (a few minutes); `make test-slow` runs those (CI
# runs `make test`, `make test-slow` and `make docs`; the slow tests run in one process: Ray and
# inductor compiles under two xdist workers once stalled). pytest exits with 5 when it collects no tests: that is not a failure.
test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m pytest -n 2 -m "not slow" ; rc=$$?; if [ $$rc -eq 5 ]; then echo "pytest: no tests collected"; exit 0; fi; exit $$rc

test-slow: $(STAMP)
	$(PY) -m pytest -m slow ; rc=$$?; if [ $$rc -eq 5 ]; then echo "pytest: no tests collected"; exit 0; fi; exit $$rc

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

format: $(STAMP)
	$(PY) -m ruff format .
	$(PY) -m ruff check --fix .

bench: $(STAMP)
	$(PY) -m benchmarks.bench_core
	$(PY) -m benchmarks.bench_envs
	$(PY) -m benchmarks.bench_shield
	$(PY) -m benchmarks.bench_torch

# All benchmarks into one markdown report (results/benchmarks/report.md).
report: $(STAMP)
	$(PY) -m benchmarks.report

# The docs site (MkDocs + mkdocstrings, API reference from the docstrings) into site/;
# warnings are errors.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) build *.egg-info
