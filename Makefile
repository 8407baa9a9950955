VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= demo_out

.PHONY: setup demo test test-slow lint bench notebooks clean

setup:
	bash scripts/setup.sh

demo: setup
	$(VENV)/bin/dsg demo --out $(OUT)

# one pytest-xdist worker per core, a test file per worker (its module fixtures built once)
TEST_WORKERS ?= $(shell nproc 2>/dev/null || echo 2)

test: setup
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-slow: setup
	$(PY) -m pytest -q -m slow

# ruff, then the import-layer contract of pyproject.toml (on this checkout's code: PYTHONPATH)
lint: setup
	$(VENV)/bin/ruff check dsg_env tasks agents tests benchmarks
	PYTHONPATH=$(CURDIR) $(VENV)/bin/lint-imports

# re-execute every notebook in place, so they are committed with their outputs and figures; each runs
# in a scratch folder (the files a notebook writes stay out of the checkout)
notebooks: setup
	@set -e; for nb in notebooks/*.ipynb; do \
		tmp=$$(mktemp -d); cp "$$nb" "$$tmp/"; echo "[notebooks] $$nb"; \
		OPEN3D_DISABLE_WEB_VISUALIZER=true nice -n 10 $(abspath $(PY)) -m nbconvert --to notebook --execute \
			--inplace --ExecutePreprocessor.timeout=1200 --ExecutePreprocessor.kernel_name=python3 \
			"$$tmp/$$(basename $$nb)"; \
		cp "$$tmp/$$(basename $$nb)" "$$nb"; rm -rf "$$tmp"; \
	done

bench: setup
	$(PY) benchmarks/sim_throughput.py
	$(PY) benchmarks/raster.py
	$(PY) benchmarks/dynthor_gen.py

clean:
	rm -rf $(OUT) .pytest_cache
