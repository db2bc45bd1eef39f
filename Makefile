# Two entry points (README): `make demo` runs the closed-loop demo, `make test` the tests.
# Both create ./.venv on first use and install the package from this checkout into it.
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_OUT ?= demo-out

.PHONY: demo test bench clean

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/antishuffle demo --out $(DEMO_OUT)

test: $(VENV)/.installed
	$(PY) -m pytest

bench: $(VENV)/.installed
	$(VENV)/bin/antishuffle bench

clean:
	rm -rf $(VENV) $(DEMO_OUT)
