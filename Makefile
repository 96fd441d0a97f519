# The two commands of the README: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test test-all clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $@

demo: setup
	$(PY) scripts/batch_track.py

test: setup
	$(PY) -m pytest -q -m "not slow" --doctest-modules torchtrack tests $(PYTEST_ARGS)

test-all: setup
	$(PY) -m pytest -q --doctest-modules torchtrack tests $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) .pytest_cache
