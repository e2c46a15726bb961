# Every target creates or reuses .venv itself: `make eetg` and `make test` work on a fresh clone.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev
export JAX_PLATFORMS ?= cpu
ARGS ?=

.PHONY: venv test test-fast lint eetg baselines table bench render clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# The dev extra (ruff, pyright, pre-commit) on top of the test install. The variable
# skips pyright-python's PyPI version check: lint needs no network.
$(DEV_STAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[test,dev]'
	touch $(DEV_STAMP)

lint: $(DEV_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	PYRIGHT_PYTHON_IGNORE_WARNINGS=1 $(BIN)/pyright

# Two workers, whole files each (session fixtures stay in one process): the suite is
# mostly single-threaded XLA compiles, so a 2-core machine runs it in about half the time.
# Files go out heaviest first (tests/conftest.py orders them; no reorder by test count).
TEST_WORKERS ?= 2
XDIST := -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder
test: $(STAMP)
	$(BIN)/python -m pytest tests $(XDIST) $(ARGS)

# The tests not marked slow or multidevice (pyproject.toml), same workers.
test-fast: $(STAMP)
	$(BIN)/python -m pytest tests $(XDIST) -m "not slow and not multidevice" $(ARGS)

# The run goes to EETG_RUN; its adaptation summary (transfer map + trial and error,
# issue 15) is printed at the end. ADAPT_ARGS are passed to `adapt`.
EETG_RUN ?= runs/eetg-small-s0
# The small default: the map over 1 random cell per type (+ each elite in its own cell), policy
# only, 3 replications (the GP noise is their spread), every elite in 4 unseen worlds (the
# hindsight oracle), 5 trials: 1,520 episodes; `adapt` alone runs the full 80 x 80 study.
ADAPT_ARGS ?= --cells-per-type 1 --no-open-loop --trials 5
# report.html of the run (80 clips in one batched rollout: about 1 min on 2 CPU cores;
# REPORT_ARGS=--no-video skips them)
REPORT_ARGS ?=
eetg: $(STAMP)
	$(BIN)/python -m eetg_jax eetg --run-dir $(EETG_RUN) $(ARGS)
	$(BIN)/python -m eetg_jax adapt $(EETG_RUN) $(ADAPT_ARGS)
	$(BIN)/python -m eetg_jax report $(EETG_RUN) $(REPORT_ARGS)
	@$(BIN)/python -c "from eetg_jax.cli.eetg import print_figures; print_figures('$(EETG_RUN)')"

baselines: $(STAMP)
	$(BIN)/python -m eetg_jax baselines $(ARGS)

table: $(STAMP)
	$(BIN)/python -m eetg_jax table $(ARGS)

bench: $(STAMP)
	$(BIN)/python -m eetg_jax bench $(ARGS)

clean:
	rm -rf $(VENV) .cache
