# Two entry points (README): `make demo` runs the closed-loop demo, `make test` the tests.
# Both create ./.venv on first use and install the package from this checkout into it.
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_OUT ?= demo-out

.PHONY: demo test bench warmup clean

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

# The numba kernels compiled into their cache once, at install time (10-30 s): no service
# compiles on its start (antishuffle/kernel_cache.py).  Again whenever a kernel module changes.
$(VENV)/.warm: $(VENV)/.installed ecu/_kernels.py antishuffle/physics/_kernels.py antishuffle/apps/closed_loop_kernel.py
	$(VENV)/bin/antishuffle warmup
	touch $@

warmup: $(VENV)/.warm

demo: $(VENV)/.warm
	$(VENV)/bin/antishuffle demo --out $(DEMO_OUT)

test: $(VENV)/.warm
	$(PY) -m pytest

bench: $(VENV)/.warm
	$(VENV)/bin/antishuffle bench

clean:
	rm -rf $(VENV) $(DEMO_OUT)
