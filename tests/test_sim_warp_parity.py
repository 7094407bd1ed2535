"""The MuJoCo Warp backend against the native one, on Warp's CPU device.

Both backends step the cpu scene from the same initial states with the same PD targets: 4 envs, two
on μ = 1.0 and two on μ = 0.1, one of each standing and one given 1 m/s forward. mujoco_warp computes
in float32 and the native backend in float64, so they separate slowly; contacts that slip are the most
sensitive (a stick/slip switch one substep apart grows into mm). Tolerances, over 10 control steps
(0.2 s, 20 substeps), measured errors in brackets (warp-lang 1.19.0, mujoco-warp 3.11.0, mujoco 3.11.0):

    μ = 1.0: base position 1e-4 m [< 1e-5], joint angles 1e-3 rad [< 1e-5], base velocity 1e-3 m/s
             [< 1e-5], foot contact force 0.5 N [2e-3 N of ~450 N peaks]
    μ = 0.1: base position 2e-3 m [3e-4], joint angles 3e-2 rad [8e-3], base velocity 0.1 m/s [0.03],
             vertical foot force (both feet) averaged over the window 20 % of the robot's weight
             [4 % and 14 %]: the sensor samples one substep per control step, and on ice that sample
             often falls on an impact whose timing differs by a substep; the base velocity bound
             already bounds the impulse

Foot contact flags and bad-contact flags must agree exactly. The first run compiles Warp's kernels
(measured ~30 s for the cpu scene on this 2-core machine with a cold kernel cache; later runs load
them from the cache in ~2 s).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

pytest.importorskip("warp", reason="warp-lang is not installed (the mujoco_warp backend is optional)")
pytest.importorskip("mujoco_warp", reason="mujoco-warp is not installed (the mujoco_warp backend is optional)")

from woi.assets import scene  # noqa: E402
from woi.sim.backends import make_backend  # noqa: E402
from woi.sim.mujoco_cpu import MujocoCpuBackend  # noqa: E402
from woi.sim.mujoco_warp import MujocoWarpBackend  # noqa: E402

CFG = scene.CPU_SCENE
N = 4
MU = torch.tensor([1.0, 0.1, 1.0, 0.1])
VX = torch.tensor([0.0, 0.0, 1.0, 1.0])
STEPS = 10
HIGH, LOW = MU == 1.0, MU == 0.1


def _reset(backend, ids=None):
    ids = torch.arange(N) if ids is None else ids
    n = len(ids)
    lin_vel = torch.zeros(n, 3)
    lin_vel[:, 0] = VX[ids]
    backend.reset(ids, torch.tensor([[0.0, 0.0, CFG.base_height]]).repeat(n, 1),
                  torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1),
                  torch.tensor(CFG.default_joint_pos()).repeat(n, 1), base_lin_vel=lin_vel)


@pytest.fixture(scope="module")
def pair():
    native = MujocoCpuBackend(CFG, N, nthread=1)
    warp = MujocoWarpBackend(CFG, N, device="cpu", sim_device="cpu")
    yield native, warp
    native.close()
    warp.close()


@pytest.fixture()
def fresh(pair):
    native, warp = pair
    for b in (native, warp):
        b.set_friction(torch.arange(N), MU[:, None].repeat(1, b.num_tiles))
        b.set_gains(torch.arange(N), torch.ones(N, 1), torch.ones(N, 1))
        _reset(b)
    return native, warp


def _err(a, b, rows):
    return (a[rows] - b[rows]).abs().max().item()


def test_factory_builds_warp_backend_on_cpu():
    b = make_backend(CFG, 2, "mujoco_warp", device="cpu", sim_device="cpu", nthread=3)
    assert isinstance(b, MujocoWarpBackend) and b.num_envs == 2 and b.num_joints == len(CFG.actuated_joints)
    s = b.state()
    assert s.joint_pos.shape == (2, b.num_joints) and s.foot_force.shape == (2, 2, 3)
    assert s.joint_pos.device.type == "cpu" and s.joint_pos.dtype == torch.float32


def test_state_copied_to_another_device_is_the_same(fresh):
    """A CPU env on a GPU machine gets the state through one packed copy; here both devices are the
    CPU, so force that path and compare it with the zero-copy one."""
    _, warp = fresh
    warp.step(torch.tensor(CFG.default_joint_pos(), dtype=torch.float32).repeat(N, 1))
    direct = warp.state()
    warp._pack_state = True
    try:
        packed = warp.state()
    finally:
        warp._pack_state = False
    for f, v in vars(direct).items():
        assert getattr(packed, f).dtype == v.dtype and getattr(packed, f).shape == v.shape, f
        assert torch.equal(getattr(packed, f), v), f


def test_initial_state_matches(fresh):
    native, warp = fresh
    a, b = native.state(), warp.state()
    for f in ("base_pos", "base_quat", "base_lin_vel", "joint_pos", "foot_pos", "foot_vel", "joint_torque"):
        assert torch.allclose(getattr(a, f), getattr(b, f), atol=1e-5), f
    assert torch.equal(a.foot_contact, b.foot_contact)


def test_trajectory_parity_on_high_and_low_friction(fresh):
    native, warp = fresh
    gen = torch.Generator().manual_seed(0)
    default = torch.tensor(CFG.default_joint_pos(), dtype=torch.float32)
    force_sum = {id(native): 0.0, id(warp): 0.0}
    for _ in range(STEPS):
        targets = default + 0.1 * torch.randn(N, len(default), generator=gen)
        a, b = native.step(targets), warp.step(targets)
        assert not a.unstable.any() and not b.unstable.any()
        assert torch.equal(a.foot_contact, b.foot_contact)
        assert torch.equal(a.bad_contact, b.bad_contact)
        assert torch.allclose(a.time, b.time, atol=1e-5)
        assert _err(a.base_pos, b.base_pos, HIGH) < 1e-4
        assert _err(a.joint_pos, b.joint_pos, HIGH) < 1e-3
        assert _err(a.base_lin_vel, b.base_lin_vel, HIGH) < 1e-3
        assert _err(a.foot_force, b.foot_force, HIGH) < 0.5
        assert _err(a.base_pos, b.base_pos, LOW) < 2e-3
        assert _err(a.joint_pos, b.joint_pos, LOW) < 3e-2
        assert _err(a.base_lin_vel, b.base_lin_vel, LOW) < 0.1
        force_sum[id(native)] = force_sum[id(native)] + a.foot_force[..., 2].sum(1)
        force_sum[id(warp)] = force_sum[id(warp)] + b.foot_force[..., 2].sum(1)
    weight = float(native.base_model.body_subtreemass[1] * 9.81)
    mean_force_err = (force_sum[id(native)] - force_sum[id(warp)]).abs() / STEPS
    assert (mean_force_err[HIGH] < 0.01 * weight).all() and (mean_force_err < 0.2 * weight).all(), mean_force_err
    # The PD torque is recomputed from each backend's own state: it agrees where the state does.
    assert _err(a.joint_torque, b.joint_torque, HIGH) < 0.05


def test_sliding_feet_decelerate_the_same(fresh):
    """Given 1 m/s forward with the PD holding the default pose, the robot lands (control step 3) and
    its feet stick on μ = 1.0 but skid on for several cm on μ = 0.1 (measured: -3 mm and +36 mm over
    the next 6 steps); both backends must see the same skid and the same loss of base speed."""
    native, warp = fresh
    default = torch.tensor(CFG.default_joint_pos(), dtype=torch.float32).repeat(N, 1)
    for _ in range(3):
        a, b = native.step(default), warp.step(default)
    assert a.foot_contact.all() and b.foot_contact.all()       # landed
    start = (a.foot_pos[..., 0].mean(1), b.foot_pos[..., 0].mean(1))
    for _ in range(6):
        a, b = native.step(default), warp.step(default)
    skid_n, skid_w = a.foot_pos[..., 0].mean(1) - start[0], b.foot_pos[..., 0].mean(1) - start[1]
    for skid in (skid_n, skid_w):
        assert skid[3] > 0.02 and abs(float(skid[2])) < 0.01, skid   # ice skids, μ = 1.0 sticks
    assert (skid_n - skid_w).abs().max() < 2e-3, (skid_n, skid_w)
    assert _err(a.base_lin_vel, b.base_lin_vel, torch.ones(N, dtype=torch.bool)) < 1e-2


def test_per_env_friction_and_selected_resets(fresh):
    native, warp = fresh
    mu = torch.linspace(0.1, 1.0, warp.num_tiles)
    warp.set_friction(torch.tensor([2]), mu[None])
    assert np.allclose(warp.tile_friction(2), mu.numpy(), atol=1e-6)
    assert np.allclose(warp.tile_friction(1), 0.1) and np.allclose(warp.tile_friction(3), 0.1)
    targets = torch.tensor(CFG.default_joint_pos(), dtype=torch.float32).repeat(N, 1)
    for _ in range(3):
        warp.step(targets)
    before = warp.state()
    _reset(warp, torch.tensor([1]))
    _reset(native, torch.tensor([1]))
    after = warp.state()
    keep = torch.tensor([True, False, True, True])
    assert torch.equal(after.base_pos[keep], before.base_pos[keep])
    assert torch.equal(after.foot_force[keep], before.foot_force[keep])   # sensors of the others untouched
    ref = native.state()
    assert torch.allclose(after.base_pos[1], ref.base_pos[1], atol=1e-6)
    assert torch.allclose(after.foot_pos[1], ref.foot_pos[1], atol=1e-5)
    assert float(after.time[1]) == 0.0


def test_nan_targets_flag_unstable_and_hold_state(fresh):
    _, warp = fresh
    targets = torch.tensor(CFG.default_joint_pos(), dtype=torch.float32).repeat(N, 1)
    before = warp.step(targets)
    targets[2, 0] = float("nan")
    s = warp.step(targets)
    assert s.unstable.tolist() == [False, False, True, False]
    assert torch.equal(s.base_pos[2], before.base_pos[2]) and torch.equal(s.time[2], before.time[2])
    assert torch.isfinite(s.joint_torque).all()
    s = warp.step(torch.tensor(CFG.default_joint_pos(), dtype=torch.float32).repeat(N, 1))
    assert not s.unstable.any() and torch.isfinite(s.base_pos).all()


def test_bad_inputs_name_the_value():
    b = MujocoWarpBackend(CFG, 1, device="cpu", sim_device="cpu")
    with pytest.raises(ValueError, match="friction μ"):
        b.set_friction(torch.tensor([0]), torch.full((1, b.num_tiles), 3.0))
    with pytest.raises(ValueError, match="tiles per env"):
        b.set_friction(torch.tensor([0]), torch.ones(1, 2))
    with pytest.raises(IndexError, match="env ids"):
        b.push(torch.tensor([5]), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="targets must have shape"):
        b.step(torch.zeros(2, b.num_joints))


def test_missing_warp_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco_warp", None)   # makes `import mujoco_warp` raise ImportError
    with pytest.raises(ImportError, match="warp-lang and mujoco-warp"):
        MujocoWarpBackend(CFG, 1, device="cpu", sim_device="cpu")


def test_env_on_warp_matches_env_on_native():
    """The whole env (domain randomisation: pelvis mass and CoM, motor strength, init noise, tile μ
    fields) on either backend, same seed, zero actions: the same observations (measured over 10
    steps: policy observations within 3e-6, critic 3e-5, rewards 4e-8)."""
    from woi.configs.presets import experiment  # noqa: PLC0415
    from woi.envs.locomotion import LocomotionEnv  # noqa: PLC0415

    envs = []
    for backend in ("mujoco_cpu", "mujoco_warp"):
        cfg = experiment("cpu").env
        cfg.num_envs, cfg.nthread = N, 1
        envs.append(LocomotionEnv(cfg, backend=backend))
    native, warp = envs
    assert warp.sim.sim_device.type in ("cpu", "cuda") and warp.sim.device.type == "cpu"
    assert np.allclose(native.sim.tile_friction(1), warp.sim.tile_friction(1), atol=1e-6)
    # The randomised pelvis mass and gains reached the Warp model rows of each world.
    bid = native.sim.base_model.body("pelvis").id
    for i in range(N):
        assert abs(float(warp.sim._body_mass[i, bid]) - native.sim.models[i].body_mass[bid]) < 1e-4
        assert np.allclose(warp.sim.kp[i].cpu().numpy(), native.sim.kp[i], rtol=1e-6)
    actions = torch.zeros(N, native.num_actions)
    for _ in range(10):
        obs_n, rew_n, done_n, _ = native.step(actions)
        obs_w, rew_w, done_w, _ = warp.step(actions)
        assert torch.equal(done_n, done_w)
        for key in obs_n.keys():
            tol = 1e-3 if key in ("critic", "privileged") else 1e-4
            assert torch.allclose(obs_n[key], obs_w[key], atol=tol), (key, (obs_n[key] - obs_w[key]).abs().max())
        assert torch.allclose(rew_n, rew_w, atol=1e-5)
    for e in envs:
        e.close()
