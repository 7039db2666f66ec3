# make test: create .venv, install the project with its test extras, lint, type-check, test.
# make demo: record a few sim episodes, label them with the stub VLM, print the summary.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
TORCH_VERSION ?= 2.13.0
TORCH_CPU_INDEX ?= https://download.pytorch.org/whl/cpu

.PHONY: test lint typecheck pytest demo bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	@# torch first, pinned to the tested release, so that the project's `torch>=2.4,<3` is met.
	@# With an NVIDIA GPU: the default index's wheel (it bundles CUDA). Without one: the CPU
	@# build from TORCH_CPU_INDEX, a tenth of the download (wheels already on the machine,
	@# pip's --find-links, are taken as well). That index gets one quick try (no retries, a
	@# 5 s socket timeout) with its errors kept in $(VENV)/torch-cpu-index.log, then one line
	@# and the default index: a machine without it waits seconds, not minutes of retries.
	if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi >/dev/null 2>&1; then \
	  $(PY) -m pip install -q torch==$(TORCH_VERSION); \
	elif ! $(PY) -m pip install -q --retries 0 --timeout 5 --index-url $(TORCH_CPU_INDEX) \
	    torch==$(TORCH_VERSION) 2>$(VENV)/torch-cpu-index.log; then \
	  echo "$(TORCH_CPU_INDEX) unreachable (see $(VENV)/torch-cpu-index.log): torch from the default index"; \
	  $(PY) -m pip install -q torch==$(TORCH_VERSION); \
	fi
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

pytest: $(STAMP)
	$(VENV)/bin/pytest -n 2 --dist loadgroup -q

test: lint typecheck pytest

DEMO_DIR ?= demo_eps
demo: $(STAMP)
	$(VENV)/bin/bpp-sim record drawer_search $(DEMO_DIR) -n 4 --seed 0
	$(VENV)/bin/bpp-label $(DEMO_DIR) --task drawer_search
	@echo
	@echo "Review the keyframes in the browser:"
	@echo "  $(VENV)/bin/bpp-view $(DEMO_DIR) --task drawer_search"

bench: $(STAMP)
	$(PY) benchmarks/label_remote.py
	$(PY) benchmarks/label_stub.py

clean:
	rm -rf $(VENV) $(DEMO_DIR) .mypy_cache .ruff_cache .pytest_cache
