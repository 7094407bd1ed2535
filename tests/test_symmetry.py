"""The left/right mirror of actions and observations: an involution on every group, the same as the physics
mirrored (a mirrored start and mirrored actions give the mirrored observations), and wired into PPO."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from woi.assets import g1, scene
from woi.envs import observations as ob
from woi.envs.symmetry import Mirror, joint_mirror
from woi.sim.mujoco_cpu import MujocoCpuBackend


def test_joint_mirror_pairs_sides_and_flips_roll_and_yaw():
    index, sign = joint_mirror(g1.G1_JOINTS)
    names = g1.G1_JOINTS
    assert names[int(index[names.index("left_knee_joint")])] == "right_knee_joint"
    assert names[int(index[names.index("right_wrist_yaw_joint")])] == "left_wrist_yaw_joint"
    assert int(index[names.index("waist_roll_joint")]) == names.index("waist_roll_joint")
    flipped = {n for n, s in zip(names, sign.tolist()) if s < 0}
    assert "waist_yaw_joint" in flipped and "left_hip_roll_joint" in flipped and "right_shoulder_yaw_joint" in flipped
    assert not flipped & {"left_knee_joint", "waist_pitch_joint", "right_ankle_pitch_joint"}
    with pytest.raises(ValueError, match="left_hip_roll_joint"):
        joint_mirror(("left_hip_roll_joint", "left_knee_joint", "right_knee_joint"))


@pytest.mark.parametrize("names", [g1.G1_LEG_JOINTS, g1.G1_JOINTS])
def test_every_group_mirrors_back_to_itself(names):
    j, n = len(names), 5
    mirror = Mirror(names)
    shapes = {"policy": (n, ob.actor_dim(j)), "estimator": (n, 7, ob.estimator_dim(j)), "privileged": (n, 18),
              "critic": (n, ob.actor_dim(j) + 1 + 18), "history": (n, 3, j, 9), "mu_pred": (n, 1)}
    for key, shape in shapes.items():
        x = torch.randn(shape)
        once = mirror.group(key, x)
        assert not torch.equal(once, x) or key == "mu_pred", key
        assert torch.equal(mirror.group(key, once), x), key
    a = torch.randn(n, j)
    assert torch.equal(mirror.actions(mirror.actions(a)), a)
    with pytest.raises(ValueError, match="'camera'"):
        mirror.group("camera", torch.zeros(n, 3))


def _mirrored_quat(q: torch.Tensor) -> torch.Tensor:
    """The orientation reflected through the x-z plane: roll and yaw change sign."""
    return q * torch.tensor([1.0, -1.0, 1.0, -1.0])


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_mirrored_start_and_actions_give_mirrored_observations(preset):
    """Env 1 starts as env 0's mirror image and gets the mirrored actions; after a few steps of contact-
    rich physics every observation term of env 1 is the mirror of env 0's. A wrong sign or partner in the
    mirror (or an asymmetric model) breaks this."""
    cfg = scene.scene_config(preset)
    backend = MujocoCpuBackend(cfg, num_envs=2)
    j = backend.num_joints
    names = tuple(backend.joint_names)
    mirror = Mirror(names)
    gen = torch.Generator().manual_seed(0)
    default = torch.as_tensor(cfg.default_joint_pos(), dtype=torch.float32)
    q0 = default + 0.1 * torch.randn(j, generator=gen)
    quat = torch.tensor([1.0, 0.03, -0.02, 0.2])
    quat = quat / quat.norm()
    lin, ang = torch.tensor([0.3, 0.1, 0.0]), torch.tensor([0.2, -0.1, 0.3])
    qd = 0.5 * torch.randn(j, generator=gen)
    backend.reset(torch.arange(2), torch.tensor([[0.0, 0.0, cfg.base_height]] * 2),
                  torch.stack([quat, _mirrored_quat(quat)]),
                  torch.stack([q0, mirror.actions(q0 - default) + default]),
                  base_lin_vel=torch.stack([lin, lin * torch.tensor([1.0, -1.0, 1.0])]),
                  base_ang_vel=torch.stack([ang, ang * torch.tensor([-1.0, 1.0, -1.0])]),
                  joint_vel=torch.stack([qd, mirror.actions(qd)]))
    touched = False
    for _ in range(5):   # mirrored physics drifts apart slowly (solver order, the torso inertia off-centre by 0.3 mm)
        a = 0.3 * torch.randn(j, generator=gen)
        state = backend.step(default + torch.stack([a, mirror.actions(a)]))
        touched |= bool(state.foot_contact.any())
    assert touched, "the test should exercise contact"
    commands = torch.tensor([[0.8, 0.2, -0.3]])
    context = ob.TaskContext(
        commands=torch.cat([commands, commands * torch.tensor([1.0, -1.0, -1.0])]),
        last_actions=torch.stack([a, mirror.actions(a)]), gait_phase=torch.tensor([0.1, 0.6]),
        default_joint_pos=default, effort_limit=torch.as_tensor(backend.effort_limit, dtype=torch.float32),
        mu_pred=torch.tensor([0.4, 0.4]), mu_contact=torch.tensor([0.4, 0.4]), command_scale=torch.ones(3),
        ang_vel_scale=0.25, joint_vel_scale=0.05, lin_vel_scale=2.0, body_weight=300.0)
    groups = {"policy": ob.actor_obs(state, context), "estimator": ob.estimator_obs(state, context),
              "privileged": ob.privileged_obs(state, context)}
    for key, x in groups.items():
        expected = mirror.group(key, x[:1])
        assert torch.allclose(x[1:], expected, rtol=0.1, atol=1e-2), (key, (x[1:] - expected).abs().max())
    column = ob.history_column(state, context)
    assert torch.allclose(column[1:, :, :, None], mirror.group("history", column[:1, :, :, None]),
                          rtol=0.1, atol=1e-2)
    backend.close()


def test_ppo_trains_with_mirror_augmentation_and_loss(tmp_path):
    """A tiny WoI run with both uses of the mirror: rsl_rl reports the mirror loss, finite, and the
    augmentation function puts each batch's mirror after it."""
    from woi.configs.presets import experiment
    from woi.rl.symmetry import augment
    from woi.rl.trainer import Trainer

    exp = experiment("cpu", "woi")
    exp.env.num_envs, exp.train.num_steps_per_env = 8, 4
    exp.train.symmetry.augment, exp.train.symmetry.mirror_loss_coeff = True, 0.5
    trainer = Trainer(exp, tmp_path / "run", quiet=True)
    history = trainer.learn(2)
    assert all(0.0 < r["loss/symmetry"] < 10.0 for r in history), [r.get("loss/symmetry") for r in history]
    obs = trainer.env.get_observations().select("policy", "history", "mu_pred", "estimator")
    out, actions = augment(trainer.env, obs, torch.ones(8, 12))
    assert out.batch_size[0] == 16 and actions.shape == (16, 12)
    mirror = Mirror(tuple(trainer.env.sim.joint_names))
    assert torch.equal(out["policy"][8:], mirror.group("policy", obs["policy"]))
    assert torch.equal(actions[8:], mirror.actions(torch.ones(8, 12)))
    with pytest.raises(ValueError, match="width 4"):
        augment(trainer.env, TensorDict({"detached_features": torch.zeros(8, 4)}, batch_size=[8]))
    exp.train.model.actor = "dwl"
    with pytest.raises(ValueError, match="dwl"):
        exp.train.validate()
