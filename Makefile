# Two entry points for a fresh machine: `make demo` and `make test` (both install first).
PY      := .venv/bin/python
PIP     := .venv/bin/pip
STAMP   := .venv/.installed
THREADS ?= 2

.PHONY: install demo test test-fast clean weights

install: $(STAMP)

$(STAMP): setup.cfg pyproject.toml
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
	  apt-get update && apt-get install -y libusb-1.0-0; fi
	test -x $(PY) || python3 -m venv .venv
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e .[dev]
	touch $(STAMP)

demo: install
	mkdir -p out
	.venv/bin/csgfit examples/flange.ply -o out/tree.json --mesh out/flange.stl --png out/flange.png --py out/flange.py --threads $(THREADS)

# Everything (what CI runs), the 20 slowest tests listed at the end.
test: install
	OMP_NUM_THREADS=$(THREADS) $(PY) -m pytest -x --timeout=600 --durations=20 tests

# The edit loop: all but the tests marked slow (end-to-end fits, training runs).
test-fast: install
	OMP_NUM_THREADS=$(THREADS) $(PY) -m pytest -x --timeout=600 --durations=20 -m "not slow" tests

# The shipped regpn/weights/{default,industrial,parts}.safetensors from nothing (data sets in data/, the runs in runs/; a
# re-run resumes). About 65 (the 60-minute backbone budget, then 5 minutes for the profile head of M) + 15 + 20
# minutes of training on 2 cores, plus the data sets.
weights: install
	.venv/bin/regpn ship --recipe default
	.venv/bin/regpn ship --recipe industrial
	.venv/bin/regpn ship --recipe parts

clean:
	rm -rf out build *.egg-info
