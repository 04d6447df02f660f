# The project's two front-door commands: `make demo` and `make test`.
# Both build their own virtual environment from constraints.txt on a machine with only python3 and make.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= demo_out

.PHONY: demo test test-slow lint bench clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[test]'
	touch $(STAMP)

# `pneuleg demo` prints the report's path as its last line.
demo: $(STAMP)
	$(BIN)/pneuleg demo --out $(OUT)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy pneuleg_jax pneuleg identify

# Slow tests (marked @pytest.mark.slow) do not fit CI's budget with the rest; `make test-slow`.
test: $(STAMP) lint
	$(BIN)/pytest -n 2 -q -m "not slow"

test-slow: $(STAMP)
	$(BIN)/pytest -n 2 -q -m slow

bench: $(STAMP)
	$(BIN)/python -m bench.core_bench
	$(BIN)/python -m bench.montecarlo_bench
	$(BIN)/python -m bench.compare

clean:
	rm -rf $(VENV) $(OUT)
