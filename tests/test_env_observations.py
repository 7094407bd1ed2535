"""Observation content, checked against values computed by hand from the physics state: projected gravity
of a tilted base, the actor / critic / estimator layouts, and the rolling windows (newest last, the
oldest dropping out, refilled at reset)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from woi.assets.scene import PAPER_SCENE
from woi.envs import observations as ob
from woi.envs.config import DomainRandConfig, EnvConfig, ObservationConfig
from woi.envs.geometry import quat_rotate_inverse
from woi.envs.locomotion import LocomotionEnv

L, L_EST = 4, 3


def make_env(n: int = 4, noise: bool = False, **kw) -> LocomotionEnv:
    cfg = EnvConfig(num_envs=n, seed=11, domain_rand=DomainRandConfig(enabled=False),
                    observations=ObservationConfig(noise=noise, history_length=L, estimator_history_length=L_EST),
                    **kw)
    return LocomotionEnv(cfg)


def quat_zyx(roll: float, pitch: float, yaw: float) -> torch.Tensor:
    """q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll), (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return torch.tensor([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def gravity_by_hand(roll: float, pitch: float) -> list[float]:
    """R = Rz Ry Rx; the body-frame gravity Rᵀ(0, 0, -1) = (sin p, -cos p sin r, -cos p cos r); yaw drops out."""
    return [math.sin(pitch), -math.cos(pitch) * math.sin(roll), -math.cos(pitch) * math.cos(roll)]


def slices(j: int) -> dict[str, slice]:
    names = [("command", 3), ("ang_vel", 3), ("gravity", 3), ("q", j), ("qd", j), ("action", j), ("tau", j),
             ("phase", 2)]
    out, i = {}, 0
    for name, width in names:
        out[name] = slice(i, i + width)
        i += width
    return out


def torque_by_hand(env: LocomotionEnv, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """PD law at the returned state with the nominal gains (domain randomisation off): (τ, τ_dof)."""
    s = env.state
    kp = torch.as_tensor(env.sim.nominal_kp, dtype=torch.float32)
    kd = torch.as_tensor(env.sim.nominal_kd, dtype=torch.float32)
    effort = torch.as_tensor(env.sim.effort_limit, dtype=torch.float32)
    target = env.default_joint_pos + env.cfg.action_scale * actions
    demand = kp * (target - s.joint_pos) - kd * s.joint_vel
    return torch.maximum(torch.minimum(demand, effort), -effort), demand


ANGLES = [(0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.0, -0.25, 0.0), (0.0, 0.4, 0.0), (0.2, 0.35, 1.0), (-0.5, 0.1, -2.5)]


def test_projected_gravity_of_a_tilted_base():
    n = len(ANGLES)
    env = make_env(n)
    try:
        quat = torch.stack([quat_zyx(*a) for a in ANGLES])
        pos = torch.tensor([[0.0, 0.0, 2.0]] * n)        # in the air: no contact turns the base during the step
        env.sim.reset(torch.arange(n), pos, quat, env.default_joint_pos.expand(n, -1))
        expected = torch.tensor([gravity_by_hand(r, p) for r, p, _ in ANGLES])
        # The term itself, on the state just set.
        got = ob.projected_gravity(env.sim.state(), None)
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=0)
        # Through a full env step: the policy group's gravity slice.
        obs, _, dones, _ = env.step(torch.zeros(n, env.num_actions))
        assert not dones.any()
        g = obs["policy"][:, slices(env.num_actions)["gravity"]]
        torch.testing.assert_close(g, expected, atol=2e-3, rtol=0)
        torch.testing.assert_close(g.norm(dim=1), torch.ones(n), atol=1e-5, rtol=0)
        # Forward pitch (nose down) puts gravity along body +x, a right roll (positive about x) along -y.
        assert g[3, 0] > 0.35 and g[1, 1] < -0.25
        # The critic sees the same (clean) gravity.
        torch.testing.assert_close(obs["critic"][:, slices(env.num_actions)["gravity"]], g)
    finally:
        env.close()


def test_policy_group_layout_and_content():
    n = 4
    env = make_env(n)
    try:
        j = env.num_actions
        gen = torch.Generator().manual_seed(1)
        for k in range(1, 4):
            actions = 0.3 * torch.randn(n, j, generator=gen)
            obs, _, dones, _ = env.step(actions)
            assert not dones.any()
            s, p, sl = env.state, obs["policy"], slices(j)
            assert p.shape == (n, ob.actor_dim(j)) == (n, 11 + 4 * j)
            oc = env.cfg.observations
            torch.testing.assert_close(p[:, sl["command"]], env.commands * torch.tensor(oc.command_scale))
            torch.testing.assert_close(p[:, sl["ang_vel"]], s.base_ang_vel * 0.25)
            torch.testing.assert_close(p[:, sl["q"]], s.joint_pos - env.default_joint_pos)
            torch.testing.assert_close(p[:, sl["qd"]], s.joint_vel * 0.05)
            torch.testing.assert_close(p[:, sl["action"]], actions)
            tau, _ = torque_by_hand(env, actions)
            effort = torch.as_tensor(env.sim.effort_limit, dtype=torch.float32)
            torch.testing.assert_close(p[:, sl["tau"]], tau / effort, atol=1e-4, rtol=1e-4)
            angle = 2 * math.pi * ((k * env.dt / oc.gait_period_s) % 1.0)
            torch.testing.assert_close(p[:, sl["phase"]], torch.tensor([[math.sin(angle), math.cos(angle)]] * n))
    finally:
        env.close()


def test_history_newest_column_is_current_step_and_oldest_drops_out():
    n = 4
    env = make_env(n)
    try:
        j = env.num_actions
        effort = torch.as_tensor(env.sim.effort_limit, dtype=torch.float32)
        obs = env.reset_all()
        h0 = obs["history"]
        assert h0.shape == (n, 3, j, L)
        # Right after a reset every column holds the reset state.
        assert torch.equal(h0, h0[..., -1:].expand_as(h0))
        gen = torch.Generator().manual_seed(2)
        columns = []
        for _ in range(L + 2):
            actions = 0.3 * torch.randn(n, j, generator=gen)
            prev = obs["history"]
            obs, _, dones, _ = env.step(actions)
            assert not dones.any()
            s, h = env.state, obs["history"]
            tau, _ = torque_by_hand(env, actions)
            newest = torch.stack([s.joint_pos - env.default_joint_pos, s.joint_vel * 0.05, tau / effort], dim=1)
            torch.testing.assert_close(h[..., -1], newest, atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(h[..., :-1], prev[..., 1:])       # everything moved one column back
            columns.append(h[..., -1].clone())
        # After L + 2 steps the window is exactly the last L columns, newest last: older ones are gone.
        torch.testing.assert_close(h, torch.stack(columns[-L:], dim=-1))
        assert not any(torch.equal(h[..., i], columns[0]) for i in range(L))
    finally:
        env.close()


def test_estimator_window_newest_last():
    n = 3
    env = make_env(n)
    try:
        j = env.num_actions
        effort = torch.as_tensor(env.sim.effort_limit, dtype=torch.float32)
        obs = env.reset_all()
        assert obs["estimator"].shape == (n, L_EST, ob.estimator_dim(j)) == (n, L_EST, 8 + 5 * j)
        gen = torch.Generator().manual_seed(3)
        rows = []
        for k in range(1, L_EST + 3):
            actions = 0.3 * torch.randn(n, j, generator=gen)
            prev = obs["estimator"]
            obs, _, dones, _ = env.step(actions)
            assert not dones.any()
            s, e = env.state, obs["estimator"]
            tau, demand = torque_by_hand(env, actions)
            angle = 2 * math.pi * ((k * env.dt / env.cfg.observations.gait_period_s) % 1.0)
            expected = torch.cat([
                s.base_ang_vel * 0.25, quat_rotate_inverse(s.base_quat, torch.tensor([[0.0, 0.0, -1.0]] * n)),
                s.joint_pos - env.default_joint_pos, s.joint_vel * 0.05, actions, demand / effort, tau / effort,
                torch.tensor([[math.sin(angle), math.cos(angle)]] * n)], dim=1)
            torch.testing.assert_close(e[:, -1], expected, atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(e[:, :-1], prev[:, 1:])
            rows.append(e[:, -1].clone())
        torch.testing.assert_close(e, torch.stack(rows[-L_EST:], dim=1))
    finally:
        env.close()


def test_reset_refills_the_windows_of_reset_envs_only():
    n = 3
    env = make_env(n)
    try:
        obs = None
        for _ in range(L):
            obs, _, _, _ = env.step(torch.zeros(n, env.num_actions))
        before = obs["history"]
        # Env 0 tilted past the fall angle (in the air, so nothing else ends its episode).
        pos = torch.tensor([[0.0, 0.0, 2.0]])
        env.sim.reset(torch.tensor([0]), pos, quat_zyx(0.0, 1.3, 0.0)[None], env.default_joint_pos[None])
        obs, _, dones, extras = env.step(torch.zeros(n, env.num_actions))
        assert dones.tolist() == [True, False, False] and not extras["time_outs"].any()
        assert env.episode_length_buf.tolist()[0] == 0
        h, e = obs["history"], obs["estimator"]
        assert torch.equal(h[0], h[0, ..., -1:].expand_as(h[0]))            # the reset state, L times
        assert torch.equal(e[0], e[0, -1:].expand_as(e[0]))
        torch.testing.assert_close(h[1:, ..., :-1], before[1:, ..., 1:])     # the others roll on
        assert not torch.equal(h[1], h[1, ..., -1:].expand_as(h[1]))
        # The reset env's observations describe its new, upright state.
        g = obs["policy"][0, slices(env.num_actions)["gravity"]]
        torch.testing.assert_close(g, torch.tensor([0.0, 0.0, -1.0]), atol=1e-5, rtol=0)
        assert obs["policy"][0, slices(env.num_actions)["action"]].abs().max() == 0
    finally:
        env.close()


def test_critic_is_clean_actor_plus_mu_pred_and_privileged_terms():
    n = 4
    env = make_env(n, noise=True)
    try:
        j = env.num_actions
        for _ in range(3):
            obs, _, dones, _ = env.step(0.2 * torch.ones(n, j))
            assert not dones.any()
        s, c, p = env.state, obs["critic"], obs["policy"]
        pd = ob.actor_dim(j)
        assert c.shape == (n, pd + 1 + 3 + 6 + 6 + 2 + 1)
        sl = slices(j)
        # With sensor noise on, the actor's proprioception differs from the truth; the critic's does not.
        assert not torch.allclose(p[:, sl["qd"]], c[:, sl["qd"]])
        torch.testing.assert_close(c[:, sl["qd"]], s.joint_vel * 0.05)
        down = torch.tensor([[0.0, 0, -1]] * n)
        torch.testing.assert_close(c[:, sl["gravity"]], quat_rotate_inverse(s.base_quat, down))
        torch.testing.assert_close(p[:, sl["command"]], c[:, sl["command"]])   # commands are not sensed
        i = pd
        torch.testing.assert_close(c[:, i], obs["mu_pred"][:, 0])
        i += 1
        torch.testing.assert_close(c[:, i:i + 3], quat_rotate_inverse(s.base_quat, s.base_lin_vel) * 2.0)
        i += 3
        torch.testing.assert_close(c[:, i:i + 6], s.foot_vel.reshape(n, 6))
        i += 6
        torch.testing.assert_close(c[:, i:i + 6], s.foot_force.reshape(n, 6) / env.body_weight)
        i += 6
        torch.testing.assert_close(c[:, i:i + 2], s.foot_pos[..., 2])
        i += 2
        torch.testing.assert_close(c[:, i], obs["mu_contact"][:, 0])
        assert i == c.shape[1] - 1
        torch.testing.assert_close(obs["privileged"], c[:, pd + 1:])
        # Standing, the feet carry the robot's weight (body-weight units): on average over a while, as the
        # contact sensor reads one substep and contacts chatter.
        support = []
        for _ in range(25):
            obs, _, dones, _ = env.step(0.2 * torch.ones(n, j))
            assert not dones.any()
            support.append(obs["critic"][:, pd + 10:pd + 16].reshape(n, 2, 3)[..., 2].sum(dim=1))
        assert torch.stack(support[5:]).mean().item() == pytest.approx(1.0, abs=0.15)
    finally:
        env.close()


def test_sensor_noise_has_the_configured_amplitude():
    n = 64
    env = make_env(n, noise=True)
    try:
        s = env.state
        noisy = ob.add_sensor_noise(s, env.noise_scale, torch.Generator().manual_seed(0))
        dq = noisy.joint_pos - s.joint_pos
        dqd = noisy.joint_vel - s.joint_vel
        oc = env.cfg.observations
        assert dq.abs().max() <= oc.noise_joint_pos + 1e-6 and dq.abs().max() > 0.8 * oc.noise_joint_pos
        assert dqd.abs().max() <= oc.noise_joint_vel + 1e-6 and dqd.abs().max() > 0.8 * oc.noise_joint_vel
        g_clean = ob.projected_gravity(s, None)
        g_noisy = ob.projected_gravity(noisy, None)
        torch.testing.assert_close(g_noisy.norm(dim=1), torch.ones(n))   # still a unit vector
        angle = torch.acos((g_clean * g_noisy).sum(dim=1).clamp(-1, 1))
        assert 0 < angle.max() < 3 * oc.noise_gravity
        assert torch.equal(noisy.joint_torque_demand, s.joint_torque_demand)   # the PD demand is not sensed
    finally:
        env.close()


@pytest.mark.parametrize("scene, j", [(None, 12), (PAPER_SCENE, 29)])
def test_group_shapes_for_each_preset(scene, j):
    kw = {} if scene is None else {"scene": scene, "action_scale": 0.25}
    env = make_env(2, noise=True, **kw)
    try:
        obs, rew, dones, extras = env.step(torch.zeros(2, env.num_actions))
        assert env.num_actions == j
        shapes = {k: tuple(v.shape) for k, v in obs.items()}
        assert shapes == {"policy": (2, 11 + 4 * j), "history": (2, 3, j, L), "mu_pred": (2, 1),
                          "estimator": (2, L_EST, 8 + 5 * j), "critic": (2, 11 + 4 * j + 19), "privileged": (2, 18),
                          "mu_contact": (2, 1)}
        assert all(v.dtype == torch.float32 for v in obs.values())
        assert rew.shape == (2,) and dones.shape == (2,) and extras["time_outs"].shape == (2,)
        # The history's channels line up with the joints of the actor's q (channel 0, newest column).
        q = obs["policy"][:, slices(j)["q"]]
        np.testing.assert_allclose(obs["history"][:, 0, :, -1].numpy(), q.numpy(), atol=1e-6)
    finally:
        env.close()


def test_nonfinite_observation_is_zeroed_and_counted_once_per_env_step():
    # A NaN command reaches several groups (policy, critic); it is one bad env-step, not a physics fault.
    env = LocomotionEnv(EnvConfig(num_envs=3, domain_rand=DomainRandConfig(enabled=False)))
    try:
        env.step(torch.zeros(3, env.num_actions))
        unstable = env.unstable_count
        env.commands[1, 0] = float("nan")
        obs, *_ = env.step(torch.zeros(3, env.num_actions))
        assert all(torch.isfinite(v).all() for v in obs.values())
        assert env.nonfinite_obs_count == 1 and env.unstable_count == unstable
    finally:
        env.close()


def test_nonfinite_history_column_is_zeroed_before_it_enters_the_window():
    # A torque channel made non-finite for one step (a zero effort limit: ±inf / NaN for every env): the
    # windows hold zeros for it, so later steps are finite and not counted again while it is in the window.
    env = LocomotionEnv(EnvConfig(num_envs=3, domain_rand=DomainRandConfig(enabled=False)))
    try:
        env.step(torch.zeros(3, env.num_actions))
        saved = env.effort_limit.clone()
        env.effort_limit[0] = 0.0
        obs, *_ = env.step(torch.zeros(3, env.num_actions))
        env.effort_limit.copy_(saved)
        assert env.nonfinite_obs_count == 3
        assert torch.equal(obs["history"][:, 2, 0, -1], torch.zeros(3))    # torque channel, joint 0, newest
        for _ in range(3):
            obs, *_ = env.step(torch.zeros(3, env.num_actions))
            assert all(torch.isfinite(v).all() for v in obs.values())
            assert torch.isfinite(env.obs_history.buffer).all() and torch.isfinite(env.est_history.buffer).all()
        assert env.nonfinite_obs_count == 3
    finally:
        env.close()
