#!/usr/bin/env bash
# Build .venv/ with mirrorgen (editable) and its sim, dev, ray, lerobot and bench extras (bench:
# torch 2.13.0+cpu, for bench/transfer.py and its quick test).
#
# opencv: robosuite 1.4.1 declares `opencv-python` (GUI build) while mirrorgen uses
# `opencv-python-headless`; both install the same `cv2` package, and whichever is removed
# last breaks the other. We deliberately keep only the headless build (no X11/GUI libs on
# servers and CI; robosuite only uses cv2 for array operations): install everything, then
# remove both and reinstall headless alone. `tests/test_install.py` checks the result.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
PIP=".venv/bin/python -m pip"
$PIP install -q --upgrade pip setuptools wheel 2>&1 | grep -v '^WARNING: Location' || true
$PIP install -q -e '.[sim,dev,ray,lerobot,bench]' 2>&1 | grep -v '^WARNING: Location' || true
headless=$(.venv/bin/python -c "import importlib.metadata as m; print(m.version('opencv-python-headless'))")
$PIP uninstall -q -y opencv-python opencv-python-headless 2>&1 | grep -v '^WARNING' || true
$PIP install -q --no-deps "opencv-python-headless==${headless}" 2>&1 | grep -v '^WARNING: Location' || true
# MimicGen's tasks (StackThree, Coffee, ThreePieceAssembly, ...): the mimicgen package is not on
# PyPI; CI lays a read-only copy of shared/ beside the repo with a wheel built from
# github.com/NVlabs/mimicgen (shared/vendor/README.md). It needs only robosuite at import time,
# so it goes in without its own requirements. Without the wheel the MimicGen tests skip (outside CI).
MIMICGEN_WHEEL=../shared/vendor/mimicgen-1.0.0-py3-none-any.whl
if [ -f "$MIMICGEN_WHEEL" ]; then
  $PIP install -q --no-deps "$MIMICGEN_WHEEL" 2>&1 | grep -v '^WARNING: Location' || true
fi
.venv/bin/python -c "import cv2, robosuite, mirrorgen; print('installed mirrorgen', mirrorgen.__version__, 'robosuite', robosuite.__version__, 'cv2', cv2.__version__)" 2>&1 | grep -v 'robosuite WARNING'
