# The README's two commands: `make demo` and `make test` (each does all set-up first).
.PHONY: setup demo test bench
VENV ?= .venv

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/gsmap demo -o demo_out

test: setup
	$(VENV)/bin/python -m pytest -q -p no:cacheprovider tests

bench: setup
	$(VENV)/bin/python bench/run_all.py
