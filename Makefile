VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= demo_out

.PHONY: setup demo test test-slow lint bench clean

setup:
	bash scripts/setup.sh

demo: setup
	$(VENV)/bin/dsg demo --out $(OUT)

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

lint: setup
	$(VENV)/bin/ruff check dsg_env tasks agents tests benchmarks

bench: setup
	$(PY) benchmarks/sim_throughput.py
	$(PY) benchmarks/raster.py
	$(PY) benchmarks/dynthor_gen.py

clean:
	rm -rf $(OUT) .pytest_cache
