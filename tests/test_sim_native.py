"""The native batch stepper: the same states as mujoco.rollout, bit for bit, and a clear fallback."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
import torch

from woi.assets import scene
from woi.sim import native_step, stepping
from woi.sim.mujoco_cpu import MujocoCpuBackend

try:
    native_step.load_library()
    NATIVE_REASON = ""
except native_step.NativeUnavailable as e:   # no compiler here: the backend runs on rollout, say why
    NATIVE_REASON = str(e)
needs_native = pytest.mark.skipif(bool(NATIVE_REASON), reason=f"native stepper unavailable: {NATIVE_REASON}")


def _randomised_pair(preset: str, n: int, nthread: int, seed: int = 0):
    """The same n envs (per-env tile μ, gains and trunk mass) on the native stepper and on rollout."""
    cfg = scene.scene_config(preset)
    rng = np.random.default_rng(seed)
    mu = torch.as_tensor(rng.uniform(0.1, 1.0, (n, len(cfg.tiles.boundaries()) - 1)))
    kp = torch.as_tensor(rng.uniform(0.8, 1.2, (n, 1)))
    mass = torch.as_tensor(rng.uniform(-1.0, 3.0, n))
    x = torch.as_tensor(rng.uniform(-1.0, 1.0, n))
    pair = []
    for kind in ("native", "rollout"):
        b = MujocoCpuBackend(cfg, n, nthread=nthread, stepper=kind)
        assert b.stepper == kind
        b.set_friction(torch.arange(n), mu)
        b.set_gains(torch.arange(n), kp, kp)
        b.set_body_mass(torch.arange(n), "pelvis", mass)
        stepping.reset_to_default(b, torch.arange(n), x)
        pair.append(b)
    return pair


@needs_native
@pytest.mark.parametrize("preset,nthread", [("cpu", 2), ("cpu", 3), ("paper", 1)])
def test_native_steps_are_bit_identical_to_rollout(preset, nthread):
    n = 6
    native, rollout = _randomised_pair(preset, n, nthread)
    pattern = stepping.SteppingPattern(native.cfg, n)
    # env 1 explodes (MuJoCo warns and resets it inside the step), env 4 gets NaN targets from step 5 on,
    # env 2 is pushed at step 10 and everything that falls is reset: both steppers must agree throughout
    for b in (native, rollout):
        b.reset(torch.tensor([1]), torch.tensor([[0.0, 0.0, b.cfg.base_height]]), torch.tensor([[1.0, 0, 0, 0]]),
                torch.as_tensor(b.cfg.default_joint_pos())[None], joint_vel=torch.full((1, b.num_joints), 1e4))
    flagged = 0
    for k in range(40):
        states = []
        for b in (native, rollout):
            targets = torch.as_tensor(pattern.targets(b.state().time))
            if k >= 5:
                targets[4] = float("nan")
            if k == 10:
                b.push(torch.tensor([2]), torch.tensor([[0.5, -0.3, 0.0]]))
            s = b.step(targets)
            states.append((np.concatenate([b._state, b._sens], axis=1), s))
            stepping.reset_to_default(b, torch.nonzero(stepping.fallen(s, pattern.cfg) & ~s.unstable).reshape(-1))
        (sa, ta), (sb, tb) = states
        assert np.array_equal(sa, sb), f"states part at control step {k}"
        for f in dataclasses.fields(ta):   # the SimState the native stepper builds in C, and numpy's
            assert torch.equal(getattr(ta, f.name), getattr(tb, f.name)), f"{f.name} at control step {k}"
        flagged += int(ta.unstable.sum())
    assert flagged > 0   # the bad envs were really flagged, on both
    native.close()
    rollout.close()


@needs_native
def test_more_threads_than_envs_and_odd_chunks_give_the_same_states():
    cfg = scene.CPU_SCENE
    results = []
    for nthread, chunk in [(1, 1), (4, 1), (2, 3)]:
        b = MujocoCpuBackend(cfg, 3, nthread=nthread, chunk_size=chunk, stepper="native")
        b.set_friction(torch.arange(3), torch.tensor([[0.1], [0.5], [1.0]]).expand(3, b.num_tiles))
        stepping.reset_to_default(b, torch.arange(3))
        for _ in range(15):
            b.step(torch.as_tensor(cfg.default_joint_pos()).expand(3, -1))
        results.append(b._state.copy())
        b.close()
    assert all(np.array_equal(results[0], r) for r in results[1:])
    assert not np.array_equal(results[0][0], results[0][2])   # the envs' μ made a difference


@needs_native
def test_buffers_of_the_wrong_kind_are_refused_by_name():
    b = MujocoCpuBackend(scene.CPU_SCENE, 2, stepper="native")
    s = b._native
    ok = (b._state.copy(), b._control, np.zeros_like(b._state), np.zeros_like(b._sens))
    s.step(*ok)
    with pytest.raises(ValueError, match=r"state_out must be a C-contiguous float64 array of shape \(2, "):
        s.step(ok[0], ok[1], ok[2].astype(np.float32), ok[3])
    with pytest.raises(ValueError, match=r"sens_out must be .* got float64 \(1, "):
        s.step(ok[0], ok[1], ok[2], ok[3][:1])
    with pytest.raises(ValueError, match=r"ctrl must be .* shape \(2, 'nstep', 12\)"):
        s.step(ok[0], ok[1][:, :, :3], ok[2], ok[3])
    with pytest.raises(ValueError, match="state0 must be"):
        s.step(ok[0][:, ::2], ok[1], ok[2], ok[3])
    with pytest.raises(ValueError, match=r"bad_input must be a bool array of shape \(2,\)"):
        s.step_kept(b._state, b._control, b._sens, np.zeros(2))
    with pytest.raises(ValueError, match="chunk_size must be >= 1"):
        native_step.NativeStepper(b.models, 2, chunk_size=0)
    b.close()


def test_unknown_stepper_is_named():
    with pytest.raises(ValueError, match="unknown stepper 'fast'"):
        MujocoCpuBackend(scene.CPU_SCENE, 1, stepper="fast")


def test_without_a_compiler_auto_falls_back_to_rollout_and_native_says_why(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("WOI_CACHE_DIR", str(tmp_path))       # nothing built there yet
    monkeypatch.setenv("CC", "/bin/false")                    # a compiler that always fails
    native_step._load_or_reason.cache_clear()
    try:
        with pytest.raises(native_step.NativeUnavailable, match="compiling batch_step.c failed"):
            MujocoCpuBackend(scene.CPU_SCENE, 1, stepper="native")
        with caplog.at_level(logging.WARNING, logger="woi.sim.mujoco_cpu"):
            b = MujocoCpuBackend(scene.CPU_SCENE, 1, stepper="auto")
        assert b.stepper == "rollout"
        assert "native stepper is unavailable" in caplog.text
        stepping.reset_to_default(b, torch.arange(1))
        assert not b.step(torch.as_tensor(scene.CPU_SCENE.default_joint_pos())[None]).unstable.any()
        b.close()
        monkeypatch.setenv("WOI_STEPPER", "rollout")          # the variable picks the stepper without a try
        assert MujocoCpuBackend(scene.CPU_SCENE, 1).stepper == "rollout"
        assert not list(tmp_path.rglob("*.so"))               # the failed build left nothing behind
        blocked = tmp_path / "a_file"
        blocked.write_text("")
        monkeypatch.setenv("WOI_CACHE_DIR", str(blocked))     # a cache that cannot be created: a reason, not a crash
        monkeypatch.delenv("CC")
        native_step._load_or_reason.cache_clear()
        with pytest.raises(native_step.NativeUnavailable, match="Error"):
            native_step.load_library()
    finally:
        native_step._load_or_reason.cache_clear()


def _state_by_formula(b: MujocoCpuBackend) -> dict[str, np.ndarray]:
    """The SimState fields written out from the physics state directly, without the rule table."""
    s, sens = b._state, b._sens
    qpos, qvel = s[:, b._qpos], s[:, b._qvel]
    q, qd = qpos[:, b.qpos_adr], qvel[:, b.qvel_adr]
    demand = b.kp * (b._targets - q) - b.kd * qd
    foot = np.stack([sens[:, sl] for sl in b._foot_force], axis=1)     # found, then the force on the foot
    return dict(base_pos=qpos[:, :3], base_quat=qpos[:, 3:7], base_lin_vel=qvel[:, :3], base_ang_vel=qvel[:, 3:6],
                joint_pos=q, joint_vel=qd, joint_torque_demand=demand,
                joint_torque=np.clip(demand, -b.effort_limit, b.effort_limit),
                foot_pos=np.stack([sens[:, sl] for sl in b._foot_pos], axis=1),
                foot_vel=np.stack([sens[:, sl] for sl in b._foot_vel], axis=1),
                foot_force=-foot[..., 1:4], foot_contact=foot[..., 0] > 0,
                bad_contact=(sens[:, b._bad_contact] > 0).any(axis=1), time=s[:, 0])


@pytest.mark.parametrize("preset", ["cpu", "paper"])
@pytest.mark.parametrize("stepper", ["native", "rollout"])
def test_state_table_gives_the_fields_their_formulas_give(preset, stepper):
    if stepper == "native" and NATIVE_REASON:
        pytest.skip(f"native stepper unavailable: {NATIVE_REASON}")
    n = 4
    b = MujocoCpuBackend(scene.scene_config(preset), n, nthread=2, stepper=stepper)
    b.set_gains(torch.arange(n), torch.tensor([[0.8], [1.0], [1.1], [1.2]]), torch.ones(n, 1))
    stepping.reset_to_default(b, torch.arange(n))
    pattern = stepping.SteppingPattern(b.cfg, n)
    contacts = 0
    for _ in range(12):
        s = b.step(torch.as_tensor(pattern.targets(b.state().time)))
        want = _state_by_formula(b)
        for f in dataclasses.fields(s):
            if f.name == "unstable":
                continue
            got = getattr(s, f.name)
            expected = torch.as_tensor(np.ascontiguousarray(want[f.name]),
                                       dtype=torch.bool if got.dtype == torch.bool else torch.float32)
            assert got.shape == expected.shape, f.name
            assert torch.equal(got, expected), f"{f.name}: {got} != {expected}"
        contacts += int(s.foot_contact.sum())
    assert contacts > 0                       # the feet touched the floor: the contact rules were exercised
    b.close()


@needs_native
def test_a_model_changed_outside_the_per_env_fields_is_named():
    b = MujocoCpuBackend(scene.CPU_SCENE, 3, stepper="native")
    stepping.reset_to_default(b, torch.arange(3))
    hold = torch.as_tensor(scene.CPU_SCENE.default_joint_pos()).expand(3, -1)
    b.models[2].dof_damping[6] += 0.5          # not a field the backend's setters change per env
    with pytest.raises(ValueError, match=r"env 2's MjModel differs from the others in dof_damping"):
        for _ in range(3):                      # checked one env per step, in turn
            b.step(hold)
    b.close()
    with pytest.raises(ValueError, match="per_env_fields: 'not_an_array' is not an MjModel array"):
        native_step.NativeStepper(b.models, 1, per_env_fields=("not_an_array",))
