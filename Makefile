# The two commands of the README: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test test-code-paths test-all clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $@

demo: setup
	$(PY) scripts/batch_track.py

# The suite, then the batch-invariance tests again on MKL's and ATen's AVX2 code paths (the
# ones an AMD or an older Intel CPU takes), so that a developer's AVX-512 machine runs them too.
test: setup
	$(PY) -m pytest -q -m "not slow" --doctest-modules torchtrack tests $(PYTEST_ARGS)
	@$(MAKE) --no-print-directory test-code-paths

test-code-paths: setup
	@if $(PY) -c "import sys, torch; sys.exit(torch.backends.cpu.get_cpu_capability() not in ('AVX2', 'AVX512'))"; then \
	  echo "batch-invariance tests with MKL_CBWR=AVX2 ATEN_CPU_CAPABILITY=avx2"; \
	  MKL_CBWR=AVX2 ATEN_CPU_CAPABILITY=avx2 $(PY) -m pytest -q -m "batch_invariance and not slow" tests $(PYTEST_ARGS); \
	else \
	  echo "batch-invariance rerun skipped: this CPU has no AVX2 code path"; \
	fi

test-all: setup
	$(PY) -m pytest -q --doctest-modules torchtrack tests $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) .pytest_cache
