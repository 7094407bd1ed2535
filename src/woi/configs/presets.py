"""Presets and methods as small diffs of the base configs (the config types are woi.envs.config,
woi.rl.config and the root woi.rl.experiment.Experiment; this module holds only values).

Presets pick the robot model and physics (`cpu`: 12 leg DoF on 2 CPU cores; `cpu_waist`: the same
with the waist yaw unlocked; `paper`: 29 DoF, the paper's setting, the config to run on a GPU).
Methods pick the policy architecture, its observations and its friction range (paper Table 1 and
§4.1 ablations).
"""

from __future__ import annotations

import json
from dataclasses import replace

from woi.assets.scene import CPU_SCENE, PAPER_SCENE, scene_config
from woi.envs.config import EnvConfig, ObservationConfig
from woi.rl.config import ModelConfig, TrainConfig
from woi.rl.experiment import Experiment

PRESETS = ("cpu", "cpu_waist", "paper")
# Presets that are another preset with only the robot model changed (same envs, steps per env, timestep,
# training settings), so that schedules tuned for the other carry over.
ROBOT_MODEL_VARIANT_OF = {"cpu_waist": "cpu"}
METHODS = ("woi", "wo_vlm", "wo_estimator", "wo_both", "woi_1dcnn", "woi_lstm", "legged_gym", "dwl")


# The cpu presets' WoI network (its ablations' too; the baselines keep the base MLPs): every part of Fig. 2
# at half the base sizes, with an estimator window of 5 steps (0.1 s) instead of 10. Through the same
# schedule it learned as much per env step and walked ice as well as the base sizes, and it trains at ≈ 0.6
# of the bare env's rate against ≈ 0.45 (benchmarks/train_throughput.py). Table 3's ablations and the earlier
# shipped WoI policy have the base sizes; `--set` with CPU_BASE_NETWORK_OVERRIDES trains those.
CPU_NETWORK = dict(latent_dim=16, estimator_hidden=16, hidden_dims=(128, 64, 32), critic_hidden_dims=(128, 64, 32))
CPU_ESTIMATOR_WINDOW = 5


def _model_overrides(values: dict) -> tuple[str, ...]:
    """`values` as `--set train.model.NAME=JSON` overrides."""
    return tuple(f"train.model.{name}={json.dumps(value, separators=(',', ':'))}" for name, value in values.items())


# CPU_NETWORK as overrides, for a run of another preset that carries the cpu network (a widened cpu checkpoint).
CPU_NETWORK_OVERRIDES = _model_overrides(CPU_NETWORK)
# The base values of the fields CPU_NETWORK and CPU_ESTIMATOR_WINDOW change, as `--set` overrides (JSON values).
CPU_BASE_NETWORK_OVERRIDES = (
    f"env.observations.estimator_history_length={ObservationConfig().estimator_history_length}",
    *_model_overrides({name: getattr(ModelConfig(), name) for name in CPU_NETWORK}),
)


def env_config(preset: str) -> EnvConfig:
    if preset == "cpu":
        # Friction curriculum: start on μ ≥ 0.6 and widen to the full range over ~9M env steps, so
        # the policy learns to walk before it learns ice (a CPU-trained G1 took ~14M steps to walk on
        # high μ alone).
        env = EnvConfig(scene=CPU_SCENE, num_envs=256)
        env.friction = replace(env.friction, curriculum_start_low=0.6, curriculum_steps=36_000)
        return env
    if preset in ROBOT_MODEL_VARIANT_OF:
        return replace(env_config(ROBOT_MODEL_VARIANT_OF[preset]), scene=scene_config(preset))
    if preset == "paper":
        # mjlab's per-joint action scale 0.25·effort/kp is ~0.55–0.9 rad for the legs; we keep one
        # scalar (0.25 rad, unitree_rl_gym) so both presets share the action semantics.
        return EnvConfig(scene=PAPER_SCENE, num_envs=4096)
    raise ValueError(f"unknown preset {preset!r}; choose one of {PRESETS}")


def _method_diff(method: str, env: EnvConfig, model: ModelConfig) -> tuple[EnvConfig, ModelConfig]:
    if method == "woi":
        return env, model
    if method == "wo_vlm":
        return replace(env, oracle=replace(env.oracle, enabled=False)), replace(model, use_mu_pred=False)
    if method == "wo_estimator":
        return env, replace(model, use_estimator=False)
    if method == "wo_both":
        return (replace(env, oracle=replace(env.oracle, enabled=False)),
                replace(model, use_mu_pred=False, use_estimator=False))
    if method == "woi_1dcnn":
        return env, replace(model, history_encoder="cnn1d")
    if method == "woi_lstm":
        return env, replace(model, history_encoder="lstm")
    if method == "legged_gym":
        # MLP on proprioception, no history, no friction input; μ ∈ [0.5, 1.25] (paper Table 1).
        env = replace(env, friction=replace(env.friction, mu_range=(0.5, 1.25)),
                      oracle=replace(env.oracle, enabled=False))
        return env, replace(model, actor="mlp")
    if method == "dwl":
        # Denoising world model over the proprioceptive history; μ ∈ [0.2, 2.0] (paper Table 1).
        env = replace(env, friction=replace(env.friction, mu_range=(0.2, 2.0)),
                      oracle=replace(env.oracle, enabled=False))
        return env, replace(model, actor="dwl")
    raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")


def experiment(preset: str = "cpu", method: str = "woi") -> Experiment:
    env = env_config(preset)
    train = TrainConfig()
    cpu_family = ROBOT_MODEL_VARIANT_OF.get(preset, preset) == "cpu"
    if cpu_family:
        # 2 PPO epochs, not rsl_rl's 5: over the whole 35M-step schedule the curves per env step match
        # and the ice checkpoints were no worse, at 1.33x the wall-clock speed.
        train = replace(train, ppo=replace(train.ppo, num_learning_epochs=2))
    if preset == "paper":
        train = replace(train, model=replace(train.model, hidden_dims=(512, 256, 128)), max_iterations=30000)
    env, model = _method_diff(method, env, train.model)
    if cpu_family and model.actor == "woi":
        env.observations = replace(env.observations, estimator_history_length=CPU_ESTIMATOR_WINDOW)
        model = replace(model, **CPU_NETWORK)
    return Experiment(preset, method, env, replace(train, model=model))

