# mirrorgen developer entry points. Every target works from a fresh clone: they depend on
# `install`, which builds .venv/ once (re-run when pyproject.toml changes).
SHELL := /bin/bash
PY := .venv/bin/python
STAMP := .venv/.mirrorgen-installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export PYTHONHASHSEED := 0

.PHONY: install test demo bench bench-transfer foreign sample clean sysdeps

install: $(STAMP)

# Offscreen rendering needs EGL + Mesa (CPU). Installed only when missing and when root.
sysdeps:
	@if ! ldconfig -p | grep -q 'libEGL.so.1' || ! ldconfig -p | grep -q 'libGL.so.1'; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing EGL/Mesa for offscreen rendering"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	      libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglx-mesa0 libosmesa6 >/dev/null; \
	  else echo "warning: EGL/GL libraries missing; install libegl1 libgl1-mesa-dri for rendering" >&2; fi; \
	fi

$(STAMP): pyproject.toml scripts/install.sh
	@$(MAKE) --no-print-directory sysdeps
	bash scripts/install.sh
	@touch $@

# The suite runs in TEST_WORKERS processes (pytest-xdist), whole files to a worker; they share
# the simulator recordings (tests/conftest.py). TEST_WORKERS=0 runs it in this process.
TEST_WORKERS ?= 2
test: install
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

demo: install
	bash scripts/demo.sh

bench: install
	$(PY) -m bench.run $(BENCH_ARGS)

# Policy transfer (bench/transfer.py): BC on originals / twins / both, evaluated in robosuite on
# both sides. Needs the bench extra (torch); installs only it if missing (not the whole
# extra set, which would bring back robosuite's GUI opencv). TRANSFER_ARGS e.g. --workers 2.
bench-transfer: install
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q $$($(PY) -c "import tomllib; \
	  print(*tomllib.load(open('pyproject.toml', 'rb'))['project']['optional-dependencies']['bench'])")
	OMP_NUM_THREADS=1 $(PY) -m bench.transfer $(TRANSFER_ARGS)

# Foreign recordings (bench/foreign.py, issue #31): every task and arm the docs claim, recorded the
# way other people's data looks, mirrored and judged in robosuite (about an hour on 2 cores).
# FOREIGN_ARGS e.g. --seeds 3 --update-docs, or --only Lift,Coffee_D2.
foreign: install
	$(PY) -m bench.foreign $(FOREIGN_ARGS)

# Regenerate the shipped sample dataset (deterministic: fixed seeds).
sample: install
	$(PY) -m mirrorgen record --task Stack --demos 3 --side left --seed 7 \
	  --cameras agentview,robot0_eye_in_hand --image-size 84 \
	  --overwrite mirrorgen/data/sample_stack.hdf5

clean:
	rm -rf .venv build dist *.egg-info .pytest_cache
