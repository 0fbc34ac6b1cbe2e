"""ShieldConfig: the shield's settings, validated once and shared by every adapter."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from safe_joint_env import JointLimitShield, ShieldConfig, VectorJointLimitShield
from safe_joint_env.errors import DisturbanceError, SafeJointError


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"method": "robust"}, r"method to be one of \('viability', 'naive'\), got 'robust'"),
        ({"projection": "tanh"}, r"projection to be one of \('clip', 'scale'\), got 'tanh'"),
        ({"bound": "exact"}, r"bound to be one of \('paper', 'multistep'\), got 'exact'"),
        ({"on_invalid_action": "ignore"}, r"on_invalid_action to be one of \('raise', 'brake'\)"),
        ({"info": "none"}, r"info to be one of \('full', 'lean'\), got 'none'"),
        ({"intervention_penalty": -0.1}, r"intervention_penalty to be finite and >= 0, got -0.1"),
        ({"intervention_penalty": float("nan")}, r"intervention_penalty to be finite"),
        ({"intervention_penalty": 10**400}, r"intervention_penalty to be finite and >= 0, got inf"),
        ({"intervention_penalty": True}, r"intervention_penalty to be a number >= 0, got True"),
        ({"intervention_penalty": "0.2"}, r"intervention_penalty to be a number >= 0, got '0.2'"),
    ],
)
def test_bad_settings_are_refused_naming_the_field(kwargs, message):
    with pytest.raises(SafeJointError, match=message):
        ShieldConfig(**kwargs)


def test_w_max_is_stored_as_numbers_and_checked_where_it_meets_the_limits():
    assert ShieldConfig(w_max=np.float32(0.5)).w_max == 0.5
    assert ShieldConfig(w_max=np.array([0.1, 0.2])).w_max == (0.1, 0.2)
    with pytest.raises(TypeError, match="w_max to be a float or an array of floats, got 'big'"):
        ShieldConfig(w_max="big")
    cfg = ShieldConfig(w_max=-1.0)  # the range needs the limits: checked by the shield
    with pytest.raises(DisturbanceError, match=r"w_max to be finite and >= 0 .* joint 0"):
        JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), cfg)


def test_frozen_hashable_and_replace_validates_again():
    cfg = ShieldConfig(w_max=(0.1, 0.2, 0.3), projection="scale")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.projection = "clip"  # type: ignore[misc]
    assert hash(cfg) == hash(ShieldConfig(w_max=[0.1, 0.2, 0.3], projection="scale"))
    assert cfg.replace(w_max=0.0).w_max == 0.0 and cfg.replace(w_max=0.0).projection == "scale"
    with pytest.raises(SafeJointError, match="projection to be one of"):
        cfg.replace(projection="squash")
    assert cfg.scale and not cfg.brake


@pytest.mark.parametrize("vector", [False, True])
def test_the_adapters_take_a_config_or_keywords_not_both(vector):
    def make(*args, **kwargs):
        if vector:
            vec = gym.make_vec("SafeJoint/PlanarReach-v0", num_envs=2, vectorization_mode="sync")
            return VectorJointLimitShield(vec, *args, **kwargs)
        return JointLimitShield(gym.make("SafeJoint/PlanarReach-v0"), *args, **kwargs)

    cfg = ShieldConfig(w_max=0.5, projection="scale", intervention_penalty=0.2, info="lean")
    a, b = make(cfg), make(w_max=0.5, projection="scale", intervention_penalty=0.2, info="lean")
    assert a.config == b.config == cfg
    assert (a.projection, a.intervention_penalty, a.info_mode) == ("scale", 0.2, "lean")
    np.testing.assert_array_equal(a.w_max if not vector else a.bounds.w_max, np.full(3, 0.5))
    with pytest.raises(TypeError, match=r"got a config and the settings \['method'\]"):
        make(cfg, method="naive")  # a keyword left at its default is not a second place
    with pytest.raises(TypeError, match="expected config to be a ShieldConfig, got dict"):
        make({"w_max": 0.5})
