"""The policy-transfer benchmark (bench/transfer.py) runs end to end and writes well-formed JSON.

A quick version only (``--quick``): Lift, the session's 5-demo recording, a few training steps,
a couple of short episodes per case. The benchmark's targets are its own report's business,
not this test's. In CI (CI=true) torch is part of the test venv (scripts/install.sh installs
the bench extra), so a missing torch fails there instead of skipping.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

if importlib.util.find_spec("torch") is None and os.environ.get("CI", "").lower() not in ("1", "true"):
    pytest.skip("torch is not installed (pip install -e '.[bench]'); the transfer benchmark trains with it",
                allow_module_level=True)

sys.path.insert(0, str(REPO))
from bench import transfer  # noqa: E402


def test_reflect_pose_is_the_conjugate_and_an_involution():
    yaw = 0.7
    q = np.array([0.1, 0.2, 0.8, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    m = transfer.reflect_pose(q)
    np.testing.assert_allclose(m[:3], [0.1, -0.2, 0.8])
    np.testing.assert_allclose(m[3:], [np.cos(-yaw / 2), 0.0, 0.0, np.sin(-yaw / 2)])  # yaw -> -yaw
    np.testing.assert_allclose(transfer.reflect_pose(m), q)


def test_wilson_interval():
    lo, hi = transfer.wilson(40, 50)
    assert 0.66 < lo < 0.8 < hi < 0.9
    assert transfer.wilson(0, 10)[0] == pytest.approx(0.0) and transfer.wilson(10, 10)[1] == pytest.approx(1.0)


@pytest.mark.sim
def test_quick_run_end_to_end(lift_lowdim, tmp_path):
    import torch  # noqa: F401  (in CI a missing torch is a failure, not a skip)

    out = tmp_path / "transfer.json"
    proc = subprocess.run([sys.executable, "-m", "bench.transfer", "--quick", "--source", f"Lift={lift_lowdim}",
                           "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads(out.read_text())
    quick = transfer.QUICK
    task = data["tasks"]["Lift"]
    assert data["settings"]["episodes_per_case"] == quick["episodes"]
    assert set(task["cases"]) == set(transfer.TRAIN_SETS)
    for ts in transfer.TRAIN_SETS:
        assert set(task["cases"][ts]) == set(transfer.EVAL_SIDES)
        for case in task["cases"][ts].values():
            assert case["episodes"] == quick["episodes"] and 0 <= case["successes"] <= case["episodes"]
            lo, hi = case["ci95"]
            assert 0.0 <= lo <= case["rate"] <= hi <= 1.0
            assert 1 <= case["mean_steps"] <= quick["horizon"]
    assert len(task["targets"]) == 5
    assert all(isinstance(t["pass"], bool) and math.isfinite(t["value"]) for t in task["targets"])
    assert task["samples"]["both"] == 2 * task["samples"]["originals"] > 0
    assert isinstance(data["all_pass"], bool)
    assert "| Lift | twins |" in proc.stdout and "targets:" in proc.stdout
