# Every target creates or reuses .venv itself: `make eetg` and `make test` work on a fresh clone.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export JAX_PLATFORMS ?= cpu
ARGS ?=

.PHONY: venv test eetg baselines table bench render clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest tests $(ARGS)

eetg: $(STAMP)
	$(BIN)/python -m eetg_jax eetg $(ARGS)

baselines: $(STAMP)
	$(BIN)/python -m eetg_jax baselines $(ARGS)

table: $(STAMP)
	$(BIN)/python -m eetg_jax table $(ARGS)

bench: $(STAMP)
	$(BIN)/python -m eetg_jax bench $(ARGS)

clean:
	rm -rf $(VENV) .cache
