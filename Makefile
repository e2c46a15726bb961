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
# .ci/system-packages installs what the render and report tests need (libosmesa6 or libegl1,
# chromium) when it is missing and this user can; else those tests skip, saying why.
test: $(STAMP)
	@.ci/system-packages gl browser
	$(BIN)/python -m pytest tests $(XDIST) $(ARGS)

# The tests not marked slow, multidevice or multiprocess (pyproject.toml), same workers.
test-fast: $(STAMP)
	@.ci/system-packages gl browser
	$(BIN)/python -m pytest tests $(XDIST) -m "not slow and not multidevice and not multiprocess" $(ARGS)

# The run goes to EETG_RUN (default: eetg's own, runs/eetg-<config>-s<seed>, so ARGS="--seed 1"
# starts another; with --budget-scale S, runs/eetg-<config>-xS-s<seed>). Typed again, it reuses the finished run of the same options (adapt and report
# still run, from their caches) or resumes a killed one (eetg --reuse). Then `adapt` (transfer
# map + trial and error, docs/adaptation.md; ADAPT_ARGS) and `report` (REPORT_ARGS). Without the GL
# library of the renderer (which .ci/system-packages installs when it can), report.html has no
# clips and one line names the package that adds them.
EETG_RUN ?=
# The small default: the map over 1 random cell per type (+ each elite in its own cell), policy
# only, 3 replications (the GP noise is their spread), every elite in 4 unseen worlds (the
# hindsight oracle), 5 trials: 1,520 episodes; `adapt` alone runs the full 80 x 80 study.
ADAPT_ARGS ?= --cells-per-type 1 --no-open-loop --trials 5
# report.html of the run (32 clips, 8 cells a type, of the whole episode at 320 x 240, in one
# batched rollout: as many frames as the 80 2-s clips it drew before, docs/cli.md;
# REPORT_ARGS=--no-video skips them, REPORT_ARGS="--clips-per-type 20" draws all 80)
REPORT_ARGS ?=
EETG := $(BIN)/python -m eetg_jax
eetg: $(STAMP)
	@.ci/system-packages gl
	@set -e; run='$(EETG_RUN)'; \
	[ -n "$$run" ] || run=$$($(EETG) eetg --print-run-dir $(ARGS)); \
	echo "$(EETG) eetg --run-dir $$run --reuse $(ARGS)"; \
	$(EETG) eetg --run-dir "$$run" --reuse $(ARGS); \
	echo "$(EETG) adapt $$run $(ADAPT_ARGS)"; \
	$(EETG) adapt "$$run" $(ADAPT_ARGS); \
	echo "$(EETG) report $$run $(REPORT_ARGS)"; \
	$(EETG) report "$$run" $(REPORT_ARGS); \
	$(BIN)/python -c "from eetg_jax.cli.eetg import print_figures; print_figures('$$run')"

# Each algorithm into runs/<algo>-<config>-x<scale>-s<seed> (small: x0.0002), beside make eetg's
# runs/eetg-small-s0 (its preset's budgets, another run); a finished run of the same
# configuration is reused, another configuration in the directory is an error naming the keys.
baselines: $(STAMP)
	$(BIN)/python -m eetg_jax baselines $(ARGS)

# Table I of the runs under runs/ at one budget scale (the scale of the most algorithms: after
# make eetg and make baselines, x0.0002; the runs left out are named).
table: $(STAMP)
	$(BIN)/python -m eetg_jax table $(ARGS)

bench: $(STAMP)
	$(BIN)/python -m eetg_jax bench $(ARGS)

clean:
	rm -rf $(VENV) .cache
