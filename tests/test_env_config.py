"""Env config: the defaults are valid and hold what the issue asks; bad values fail when the env is built,
before any physics exists, with the name of the bad field in the message."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import pytest

from woi.assets.scene import PAPER_SCENE
from woi.envs import rewards as rw
from woi.envs.config import (
    DEFAULT_REWARD_SCALES,
    CommandConfig,
    DomainRandConfig,
    EnvConfig,
    FrictionConfig,
    ObservationConfig,
    OracleConfig,
    RewardConfig,
    TerminationConfig,
)
from woi.envs.locomotion import LocomotionEnv


def test_defaults_validate_for_both_scenes():
    EnvConfig().validate(rw.TERMS)
    EnvConfig(scene=PAPER_SCENE).validate(rw.TERMS)


def test_defaults_hold_the_paper_numbers():
    cfg = EnvConfig()
    assert cfg.friction.mu_range == (0.1, 1.0)           # WoI training range
    assert cfg.oracle.rate_hz == 1.0                      # μ_pred at 1 Hz
    lo, hi = cfg.oracle.lookahead
    assert 0.5 <= lo <= hi <= 1.0                         # the tile the camera sees, 0.5–1 m ahead
    # The evaluation command (1.0, 0, 0) lies inside the training ranges.
    c = cfg.commands
    for (low, high), value in ((c.lin_vel_x, 1.0), (c.lin_vel_y, 0.0), (c.ang_vel_z, 0.0)):
        assert low <= value <= high
    assert set(DEFAULT_REWARD_SCALES) == set(cfg.rewards.scales) and "feet_slip" in cfg.rewards.scales


def test_baseline_friction_ranges_are_accepted():
    for mu_range in ((0.5, 1.25), (0.2, 2.0)):            # LeggedGym-style, DWL-style (paper Table 1)
        replace(EnvConfig(), friction=FrictionConfig(mu_range=mu_range)).validate(rw.TERMS)


def test_reward_config_is_not_shared_between_instances():
    a, b = RewardConfig(), RewardConfig()
    a.scales["alive"] = 9.0
    assert b.scales["alive"] == DEFAULT_REWARD_SCALES["alive"] != 9.0


BAD = [
    # (field named in the error, a config with that field bad)
    ("friction.mu_range", dict(friction=FrictionConfig(mu_range=(-0.1, 1.0)))),
    ("friction.mu_range", dict(friction=FrictionConfig(mu_range=(0.8, 0.3)))),
    ("friction.mu_range", dict(friction=FrictionConfig(mu_range=(0.1, 2.5)))),
    ("friction.mu_range", dict(friction=FrictionConfig(mu_range=(math.nan, 1.0)))),
    ("friction.p_*", dict(friction=FrictionConfig(p_uniform=0, p_high_to_low=0, p_low_to_high=0, p_random_tiles=0))),
    ("friction.p_*", dict(friction=FrictionConfig(p_uniform=-0.5))),
    ("friction.transition_distance", dict(friction=FrictionConfig(transition_distance=(3.0, 1.0)))),
    ("friction.segment_length", dict(friction=FrictionConfig(segment_length=(0.0, 2.0)))),
    ("friction.curriculum_steps", dict(friction=FrictionConfig(curriculum_steps=-1))),
    ("friction.curriculum_start_low", dict(friction=FrictionConfig(curriculum_steps=10, curriculum_start_low=1.5))),
    ("observations.history_length", dict(observations=ObservationConfig(history_length=0))),
    ("observations.estimator_history_length", dict(observations=ObservationConfig(estimator_history_length=0))),
    ("observations.gait_period_s", dict(observations=ObservationConfig(gait_period_s=0.0))),
    ("observations.stance_fraction", dict(observations=ObservationConfig(stance_fraction=1.0))),
    ("observations.joint_vel_scale", dict(observations=ObservationConfig(joint_vel_scale=0.0))),
    ("observations.command_scale", dict(observations=ObservationConfig(command_scale=(2.0, 2.0)))),
    ("observations.noise_joint_vel", dict(observations=ObservationConfig(noise_joint_vel=-1.0))),
    ("rewards.scales", dict(rewards=RewardConfig(scales={"tracking_lin_vel": 1.0, "moonwalk": 0.5}))),
    ("rewards.scales", dict(rewards=RewardConfig(scales={"alive": math.inf}))),
    ("rewards.tracking_sigma", dict(rewards=RewardConfig(tracking_sigma=0.0))),
    ("rewards.soft_dof_pos_limit", dict(rewards=RewardConfig(soft_dof_pos_limit=1.5))),
    ("oracle.lookahead", dict(oracle=OracleConfig(lookahead=(1.0, 0.5)))),
    ("oracle.rate_hz", dict(oracle=OracleConfig(rate_hz=0.0))),
    ("oracle.noise_std", dict(oracle=OracleConfig(noise_std=-0.1))),
    ("oracle.dropout", dict(oracle=OracleConfig(dropout=1.5))),
    ("oracle.bias", dict(oracle=OracleConfig(bias=math.nan))),
    ("commands.lin_vel_x", dict(commands=CommandConfig(lin_vel_x=(1.0, 0.0)))),
    ("commands.heading", dict(commands=CommandConfig(heading=(0.5, -0.5)))),
    ("commands.resample_time_s", dict(commands=CommandConfig(resample_time_s=0.0))),
    ("commands.standing_fraction", dict(commands=CommandConfig(standing_fraction=1.2))),
    ("commands.heading_stiffness", dict(commands=CommandConfig(heading_stiffness=-1.0))),
    ("terminations.episode_length_s", dict(terminations=TerminationConfig(episode_length_s=0.0))),
    ("terminations.max_tilt_rad", dict(terminations=TerminationConfig(max_tilt_rad=4.0))),
    ("terminations.min_base_height", dict(terminations=TerminationConfig(min_base_height=-0.1))),
    ("domain_rand.motor_strength", dict(domain_rand=DomainRandConfig(motor_strength=(0.0, 1.1)))),
    ("domain_rand.motor_strength", dict(domain_rand=DomainRandConfig(motor_strength=(1.2, 0.9)))),
    ("domain_rand.added_base_mass", dict(domain_rand=DomainRandConfig(added_base_mass=(3.0, -1.0)))),
    ("domain_rand.push_interval_s", dict(domain_rand=DomainRandConfig(push_interval_s=0.0))),
    ("domain_rand.push_max_vel", dict(domain_rand=DomainRandConfig(push_max_vel=-1.0))),
    ("domain_rand.init_joint_noise", dict(domain_rand=DomainRandConfig(init_joint_noise=-0.1))),
    ("num_envs", dict(num_envs=0)),
    ("action_scale", dict(action_scale=0.0)),
    ("action_clip", dict(action_clip=-1.0)),
    ("nthread", dict(nthread=0)),
    ("start_x", dict(start_x=(0.5, 0.0))),
    ("start_x", dict(start_x=(0.0, 1000.0))),      # beyond the floor's far end
]


@pytest.mark.parametrize("name, changes", BAD, ids=[f"{n}-{i}" for i, (n, _) in enumerate(BAD)])
def test_bad_value_fails_at_construction_naming_the_field(name, changes):
    cfg = replace(EnvConfig(num_envs=2), **changes)
    with pytest.raises(ValueError, match=re.escape(name)) as info:
        LocomotionEnv(cfg)
    if name == "rewards.scales" and "moonwalk" in str(changes):
        assert "moonwalk" in str(info.value)        # the bad term itself is named


def test_paper_scene_env_validates_too():
    with pytest.raises(ValueError, match=re.escape("observations.history_length")):
        LocomotionEnv(EnvConfig(scene=PAPER_SCENE, num_envs=2, observations=ObservationConfig(history_length=0)))
