"""Which multi-arm files mirror reads (mirrorgen.io.dataset.action_space), and the one-line reason
for every other one."""
from __future__ import annotations

import pytest

from mirrorgen.errors import MirrorgenError
from mirrorgen.io.dataset import action_space


def _args(env="TwoArmLift", robots=("Panda", "Panda"), config="single-arm-opposed", ctype="OSC_POSE", delta=True):
    kw = {"robots": list(robots), "controller_configs": {"type": ctype, "control_delta": delta}}
    if config is not None:
        kw["env_configuration"] = config
    return {"env_name": env, "env_kwargs": kw}


@pytest.mark.parametrize("env", ["TwoArmLift", "TwoArmTransport", "TwoArmHandover", "TwoArmPegInHole"])
def test_two_arm_tasks_opposed_are_read_as_two_robots(env):
    space = action_space(_args(env=env))
    assert space.robots == 2 and space.controller == "OSC_POSE" and space.delta
    assert action_space({"env_name": "Lift", "env_kwargs": {"robots": ["Panda"]}}).robots == 1


@pytest.mark.parametrize("args, why", [
    (_args(env="TwoArmMyTask"), "TwoArmMyTask: only TwoArmLift, TwoArmTransport, TwoArmHandover, TwoArmPegInHole"),
    (_args(config="single-arm-parallel"), "'single-arm-parallel'"),
    (_args(robots=("Baxter",), config="bimanual"), "bimanual robot"),
    (_args(robots=("Panda", "Sawyer")), "same model"),
    (_args(robots=("Panda", "Panda", "Panda")), "3 robots"),
    (_args(ctype="OSC_POSITION"), "OSC_POSE delta actions only"),
    (_args(delta=False), "OSC_POSE delta actions only"),
    (_args(env="Lift", config=None), "Lift: only TwoArmLift, TwoArmTransport"),
])
def test_other_multi_arm_files_are_refused_in_one_line_naming_what_is_missing(args, why):
    with pytest.raises(MirrorgenError, match="multi-arm datasets") as e:
        action_space(args, "f.hdf5")
    assert why in str(e.value) and "not supported" in str(e.value) and "\n" not in e.value.one_line()
