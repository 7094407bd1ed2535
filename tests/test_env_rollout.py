"""Random-action rollouts of both presets: no NaN/inf reaches any observation group, the VecEnv
bookkeeping stays consistent through many falls and resets, and the per-term episode logs appear.

The full-size runs (256 envs × 1000 steps per preset, as the issue asks) are marked slow; a small run
of each preset stays in the fast suite."""

from __future__ import annotations

import pytest
import torch
from tqdm import tqdm

from woi.assets.scene import PAPER_SCENE
from woi.envs.config import EnvConfig
from woi.envs.locomotion import LocomotionEnv

PRESETS = {
    "cpu": lambda n: EnvConfig(num_envs=n),
    "paper": lambda n: EnvConfig(scene=PAPER_SCENE, num_envs=n, action_scale=0.25),
}


def random_rollout(preset: str, num_envs: int, steps: int, action_std: float = 1.0, seed: int = 0) -> dict:
    env = LocomotionEnv(PRESETS[preset](num_envs))
    gen = torch.Generator().manual_seed(seed)
    stats = {"dones": 0, "time_outs": 0, "logged": set()}
    try:
        obs = env.get_observations()
        assert all(torch.isfinite(v).all() for v in obs.values())
        for _ in tqdm(range(steps), desc=f"{preset} random rollout", leave=False, mininterval=5.0):
            actions = action_std * torch.randn(num_envs, env.num_actions, generator=gen)
            obs, rewards, dones, extras = env.step(actions)
            for key, value in obs.items():
                assert torch.isfinite(value).all(), f"non-finite values in observation group {key!r}"
            assert rewards.shape == (num_envs,) and torch.isfinite(rewards).all()
            assert dones.dtype == torch.bool and dones.shape == (num_envs,)
            time_outs = extras["time_outs"]
            assert not (time_outs & ~dones).any()
            assert (env.episode_length_buf[dones] == 0).all()              # reset envs start over
            assert (env.episode_length_buf < env.max_episode_length).all()
            stats["dones"] += int(dones.sum())
            stats["time_outs"] += int(time_outs.sum())
            stats["logged"] |= set(extras["log"])
        # The env zeroes non-finite observations before returning them; none must have needed that.
        assert env.nonfinite_obs_count == 0
        stats["unstable"] = env.unstable_count
        stats["resets"] = env.reset_count - num_envs
        stats["reward_terms"] = set(env.reward_scales)
        return stats
    finally:
        env.close()


def check(stats: dict, num_envs: int) -> None:
    # Random actions make robots fall: the reset path ran many times, and each reset was a done.
    assert stats["resets"] == stats["dones"] > num_envs
    # Sim blow-ups would be reset too, but with these actions the physics must stay sound.
    assert stats["unstable"] == 0
    assert {f"Episode_Reward/{t}" for t in stats["reward_terms"]} <= stats["logged"]
    assert {"Episode/fell", "Episode/distance_x"} <= stats["logged"]


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_small_random_rollout_has_no_nan(preset):
    stats = random_rollout(preset, num_envs=8, steps=150)
    check(stats, 8)


def test_large_actions_stay_finite():
    """Actions far beyond the clip are clipped; bang-bang targets at the clip (±2.5 rad) can make the
    physics blow up (the backend flags those envs), and the env resets them before anything non-finite
    reaches an observation (checked inside the rollout)."""
    stats = random_rollout("cpu", num_envs=8, steps=60, action_std=100.0, seed=1)
    assert stats["resets"] >= stats["unstable"] and stats["resets"] > 0


@pytest.mark.slow
def test_cpu_preset_256_envs_1000_steps_no_nan():
    stats = random_rollout("cpu", num_envs=256, steps=1000)
    check(stats, 256)


@pytest.mark.slow
def test_paper_preset_256_envs_1000_steps_no_nan():
    stats = random_rollout("paper", num_envs=256, steps=1000)
    check(stats, 256)
