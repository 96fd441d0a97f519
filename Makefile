# The two commands of the README: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test test-code-paths test-all clean

setup: $(VENV)/.installed

# One OpenCV wheel (docs/design.md, "OpenCV"): the contrib build, the one whose cv2 has HOG's
# people detector in OpenCV 5. The other cv2 wheels write the same cv2/ folder, so one left in
# the venv (from before, or pulled in by hand) is removed and the contrib build's files restored.
OPENCV := opencv-contrib-python-headless
OPENCV_OTHERS := opencv-python-headless opencv-python opencv-contrib-python
PIP := $(PY) -m pip --disable-pip-version-check

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet -e '.[test]'
	@others=$$($(PIP) show $(OPENCV_OTHERS) 2>/dev/null | sed -n 's/^Name: //p'); \
	if [ -n "$$others" ]; then \
	  echo "removing" $$others "(they share cv2/ with $(OPENCV)) and reinstalling $(OPENCV)"; \
	  version=$$($(PIP) show $(OPENCV) | sed -n 's/^Version: //p'); \
	  $(PIP) uninstall --quiet --yes $$others || exit 1; \
	  $(PIP) install --quiet --force-reinstall --no-deps "$(OPENCV)==$$version" || exit 1; \
	fi
	@$(PY) -c "import cv2; cv2.HOGDescriptor.getDefaultPeopleDetector()" || \
	  { echo "cv2 has no HOG people detector: $(OPENCV) is not installed correctly in $(VENV)"; exit 1; }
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
