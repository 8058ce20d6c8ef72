# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test install lint bench clean notebooks

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip >/dev/null
	$(PY) -m pip install -c constraints.txt -e ".[deep,cluster,report,test]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rt demo --out results

test: $(STAMP)
	$(PY) -m ruff check rt tests benchmarks
	$(PY) -m pytest -q -p no:cacheprovider; rc=$$?; if [ $$rc -eq 5 ]; then echo "pytest collected no tests"; exit 0; fi; exit $$rc

lint: $(STAMP)
	$(PY) -m ruff check rt tests benchmarks

# The benchmarks (minutes each; see benchmarks/README.md and docs/benchmarks.md).
bench: $(STAMP)
	$(PY) -m pip install -c constraints.txt -e ".[bench]"
	$(PY) benchmarks/tabular.py
	$(PY) benchmarks/maxmargin.py
	$(PY) benchmarks/deep.py

# Execute every notebook and store its outputs and figures in its .ipynb (notebooks/README.md).
notebooks: $(STAMP)
	$(PY) notebooks/build.py

clean:
	rm -rf $(VENV) results .pytest_cache .hypothesis
