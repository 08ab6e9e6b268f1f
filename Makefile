# uscal: `make demo` runs the main job on a simulated capture; `make test` runs the tests.
# Each target creates .venv (if missing) and installs uscal with what it needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean syslibs

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# cadquery's OCP loads libGL.so.1 and libX11.so.6 at import.
syslibs:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libGL.so.1 ' || ! ldconfig -p 2>/dev/null | grep -q 'libX11.so.6 '; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && apt-get install -y -qq libgl1 libx11-6 >/dev/null; \
	  else \
	    echo "uscal: cadquery needs libGL.so.1 and libX11.so.6: run 'sudo apt-get install -y libgl1 libx11-6'"; \
	  fi; \
	fi

$(STAMP): pyproject.toml | $(BIN)/python syslibs
	$(BIN)/python -m pip install --quiet -e '.[cad,test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/uscal demo -o demo-output

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q

lint: $(STAMP)
	$(BIN)/ruff check .

# Runs every benchmark, then fails if any printed a missed target (exit 1).
bench: $(STAMP)
	@failed=""; for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || failed="$$failed $$b"; done; \
	if [ -n "$$failed" ]; then echo "benchmarks with a missed target or an error:$$failed"; exit 1; fi

clean:
	rm -rf $(VENV) demo-output .pytest_cache
