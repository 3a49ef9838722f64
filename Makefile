# The README's two commands: `make demo` and `make test` (each does all set-up first).
.PHONY: setup demo test bench
VENV ?= .venv

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/gsmap demo -o demo_out

test: setup
	$(VENV)/bin/python -m pytest -q -p no:cacheprovider tests

# Quick variants of the benchmarks behind docs/benchmarks.md, written to $(BENCH_OUT) so the
# committed bench/results/*.json (the issue figures, from the full runs on a quiet machine) stay.
BENCH_OUT ?= /tmp/gsmap_bench_quick
bench: setup
	mkdir -p $(BENCH_OUT)
	$(VENV)/bin/python bench/synth.py --repeats 1 --out $(BENCH_OUT)/synth.json
	$(VENV)/bin/python bench/render.py --quick --out $(BENCH_OUT)/render.json
	$(VENV)/bin/python bench/build.py --quick --out $(BENCH_OUT)/build.json
	$(VENV)/bin/python bench/locate.py --quick --work $(BENCH_OUT)/locate --out $(BENCH_OUT)/locate.json
