"""Data mirrorgen did not record (issue #31): a few foreign recordings in the suite.

Each is made by :mod:`mirrorgen.validators.foreign` the way other people's data looks (another
grasp, exploratory contact, robosuite's default observables, observations as ``env.step``
returns them, ``obs/object`` in float32), mirrored with default settings, and judged by
:func:`foreign_checks.check` in real robosuite: every low-dim key equals robosuite's own sensor
in the twin's world (at the states, or at the physics step ``env.step`` sampled), and the twin
replays within 1 mm of the reflection before the first contact. The whole matrix (every task
and arm, several seeds) is ``make foreign`` (``bench/foreign.py``).
"""
from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from foreign_checks import check

pytestmark = pytest.mark.sim

HAVE_MIMICGEN = importlib.util.find_spec("mimicgen") is not None
PRE_CONTACT_MM = 1.0

#: spec fields, and mirror's ``--arm`` for the replay: the paper's Square with a top-down grasp that
#: never turns the hand (the nut near a half turn from it at every step), contact at speed with step
#: observations in float32, MimicGen's Coffee_D2 and CoffeePreparation_D0 explored (issue #31's
#: refusals), the Kinova3 with robosuite's default observables (no robot0_joint_pos: its IK twin was
#: refused), replayed as a mirror image (its default IK twin drifts open loop: docs/tasks.md, robots)
CASES = {
    "square_keep_yaw": (dict(task="NutAssemblySquare", motion="keep_yaw", obs="states", observables="robomimic",
                             demos=2, steps=120, seed=1), "auto"),
    "square_explore_step_f32": (dict(task="NutAssemblySquare", motion="explore", obs="step", object_dtype="float32",
                                     demos=1, steps=60, seed=4), "auto"),
    "coffee_d2_explore_step": (dict(task="Coffee_D2", motion="explore", obs="step", demos=1, steps=60, seed=0), "auto"),
    "coffeeprep_d0_explore_step": (dict(task="CoffeePreparation_D0", motion="explore", obs="step", demos=1, steps=40,
                                        seed=1), "auto"),
    # the hand down over an upright can: the can near a half turn from the hand, turning through w = 0
    # within a control step; env.step's rows keep mat2pose's w >= 0, not the state's sign
    "pickplacecan_scripted_step_f32": (dict(task="PickPlaceCan", motion="scripted", obs="step", object_dtype="float32",
                                            demos=1, steps=40, seed=0), "auto"),
    "lift_kinova3_default_obs": (dict(task="Lift", robot="Kinova3", motion="scripted", obs="step", demos=1,
                                      steps=70, seed=2), "mirror-image"),
}


def _mirror(src, twin, arm: str) -> None:
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "mirror", str(src), str(twin), "-q", "--arm", arm],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    """name -> (source, default twin, twin replayed), recorded and mirrored on first use."""
    from mirrorgen.validators.foreign import ForeignSpec, record_foreign

    made = {}

    def get(name: str):
        if name not in made:
            fields, arm = CASES[name]
            if fields["task"].endswith(("_D0", "_D1", "_D2")) and not HAVE_MIMICGEN:
                pytest.skip("needs the mimicgen package")
            d = tmp_path_factory.mktemp(name)
            src, twin, replayed = d / "src.hdf5", d / "twin.hdf5", d / f"twin-{arm}.hdf5"
            record_foreign(src, ForeignSpec(**fields))
            _mirror(src, twin, "auto")
            if arm != "auto":
                _mirror(src, replayed, arm)
            made[name] = (src, twin, replayed if arm != "auto" else twin)
        return made[name]
    return get


@pytest.mark.parametrize("name", sorted(CASES))
def test_foreign_recording_mirrors_and_its_twin_is_the_simulators(foreign, name):
    src, twin, replayed = foreign(name)
    row = check(src, twin)
    assert row["source_sensor_rel_err"] <= 0.1, row  # the check reproduces the recording, to its stored precision
    assert row["sensor_rel_err"] <= 1.0, row
    if replayed != twin:
        row = check(src, replayed)
    assert row["pre_contact_mm"] <= PRE_CONTACT_MM, row
