"""The deployment runtime: the observations it builds are the training env's, bit for bit; torch and
ONNX backends act alike; a robot's RobotState becomes the SimState the observation terms read; and
`woi deploy real` drives the loopback fake G1 through the bridge and the safety layer."""

import os
import uuid

import numpy as np
import pytest
import torch
from deploy_helpers import tiny_checkpoint, tiny_export

from woi.deploy.robot_config import RobotState, g1_robot_config
from woi.deploy.runtime import (
    OnnxPolicy,
    PolicyRuntime,
    RuntimeSpec,
    TorchPolicy,
    load_runtime_policy,
    state_from_robot,
)
from woi.envs import observations as ob
from woi.rl.policy import load_policy


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory)


@pytest.fixture(scope="module")
def waist_ckpt(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory, preset="cpu_waist")


@pytest.fixture(scope="module")
def paper_ckpt(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory, preset="paper")


@pytest.fixture(scope="module")
def shipped_paper_ckpt():
    from woi.rl.checkpoint import SHIPPED_PAPER_POLICY
    return SHIPPED_PAPER_POLICY


@pytest.mark.parametrize("which", ["ckpt", "waist_ckpt", "paper_ckpt"])
def test_runtime_observations_equal_the_training_env(which, request):
    """The runtime, fed the env's state, command and μ_pred, builds exactly the env's actor inputs
    at every step (histories, gait clock, last action included), and its actions drive the env —
    for the legs preset, the legs + waist yaw one and the 29-DoF one."""
    from woi.envs.locomotion import LocomotionEnv
    from woi.eval.config import EvalConfig
    from woi.eval.runner import eval_env_config

    policy = load_policy(request.getfixturevalue(which))
    env_cfg = eval_env_config(policy.exp.env, EvalConfig(episodes=1, scenarios=("mu=1.0",)), num_envs=1)
    env_cfg.observations.noise = False          # the runtime adds none: its sensors are real
    env = LocomotionEnv(env_cfg)
    obs = env.reset_all()
    spec = RuntimeSpec.from_policy(policy)
    runtime = PolicyRuntime(spec, TorchPolicy(policy))
    steps = 0
    for _ in range(40):
        out = runtime.step(env.state, env.commands[0].numpy(), float(env.oracle.value[0]))
        for group in ("policy", "history", "mu_pred", "estimator"):
            torch.testing.assert_close(out.inputs[group], obs[group], rtol=0, atol=1e-6, msg=group)
        np.testing.assert_allclose(out.targets, spec.default_joint_pos + spec.action_scale * out.actions, atol=1e-12)
        obs, _, dones, _ = env.step(torch.as_tensor(out.actions, dtype=torch.float32)[None])
        steps += 1
        if dones[0]:
            break
    env.close()
    assert steps >= 10
    # The gait clock and the histories moved: this was not one frozen observation.
    assert runtime.step_count == steps
    assert not torch.equal(out.inputs["history"][..., 0], out.inputs["history"][..., -1])


def test_torch_and_onnx_backends_act_alike(ckpt, tmp_path_factory):
    onnx_path = tiny_export(tmp_path_factory)[0]
    spec, torch_policy = load_runtime_policy(ckpt, "torch")
    spec_onnx, onnx_policy = load_runtime_policy(onnx_path, "onnx")
    assert isinstance(onnx_policy, OnnxPolicy) and spec_onnx.joint_names == spec.joint_names
    a, b = PolicyRuntime(spec, torch_policy), PolicyRuntime(spec_onnx, onnx_policy)
    rng = np.random.default_rng(0)
    robot = g1_robot_config()
    index = robot.index(spec.joint_names)
    for k in range(15):
        state = RobotState(q=robot.default_q + 0.05 * rng.normal(size=29), dq=rng.normal(size=29),
                           tau_est=5 * rng.normal(size=29), quat=np.array([0.99, 0.05, -0.05, 0.0]),
                           gyro=0.3 * rng.normal(size=3))
        s = state_from_robot(state, index, a.targets, spec.kp, spec.kd, spec.effort_limit)
        cmd, mu = np.array([0.8, 0.0, 0.1]), 0.2 + 0.05 * k
        oa, ob_ = a.step(s, cmd, mu), b.step(s, cmd, mu)
        np.testing.assert_allclose(oa.actions, ob_.actions, atol=1e-5)
        np.testing.assert_allclose(oa.mu_est, ob_.mu_est, atol=1e-5)


def test_waist_policy_drives_the_g1_motor_slots_of_its_joints(waist_ckpt):
    """A cpu_waist policy (13 joints) maps onto the 29 G1 motors by name: the legs at 0–11 and the
    waist yaw at 12, in the G1's motor order, with the policy's own gains there."""
    from woi.assets.g1 import G1_JOINTS
    from woi.deploy.real import robot_config_for

    spec, _ = load_runtime_policy(waist_ckpt, "torch")
    assert spec.num_joints == 13 and spec.joint_names[-1] == "waist_yaw_joint"
    robot, index = robot_config_for(spec)
    assert list(index) == [G1_JOINTS.index(n) for n in spec.joint_names] == list(range(13))
    np.testing.assert_allclose(robot.kp[index], spec.kp)


def test_state_from_robot_selects_joints_and_builds_torques():
    robot = g1_robot_config()
    names = ("left_knee_joint", "right_hip_pitch_joint", "waist_yaw_joint")
    index = robot.index(names)
    q = np.linspace(-0.5, 0.5, 29)
    state = RobotState(q=q, dq=np.arange(29.0), tau_est=np.full(29, 500.0), quat=np.array([0.9, 0.1, -0.2, 0.3]),
                       gyro=np.array([0.1, 0.2, 0.3]))
    targets = np.array([0.3, -0.1, 0.0])
    kp, kd, effort = np.array([150.0, 100.0, 40.0]), np.array([4.0, 2.0, 1.0]), np.array([139.0, 88.0, 88.0])
    s = state_from_robot(state, index, targets, kp, kd, effort)
    np.testing.assert_allclose(s.joint_pos[0].numpy(), q[index], atol=1e-6)
    np.testing.assert_allclose(s.joint_vel[0].numpy(), index.astype(float), atol=1e-6)
    np.testing.assert_allclose(s.joint_torque[0].numpy(), effort, atol=1e-4)       # tau_est clipped
    np.testing.assert_allclose(s.joint_torque_demand[0].numpy(), kp * (targets - q[index]) - kd * index, rtol=1e-6)
    # The observation terms see the IMU as the robot reports it.
    quat = state.quat / np.linalg.norm(state.quat)
    np.testing.assert_allclose(ob.projected_gravity(s, None)[0].numpy(),
                               RobotState(q=q, dq=q, tau_est=q, quat=quat, gyro=state.gyro).projected_gravity(),
                               atol=1e-6)
    assert torch.isnan(s.base_pos).all()     # not measurable on the robot; no actor term reads it


def test_spec_rejects_inconsistent_shapes(ckpt):
    spec = RuntimeSpec.from_policy(load_policy(ckpt))
    import dataclasses

    with pytest.raises(ValueError, match="kp must have 12 values"):
        dataclasses.replace(spec, kp=np.ones(11))
    with pytest.raises(ValueError, match="'history' has shape"):
        dataclasses.replace(spec, input_shapes={**spec.input_shapes, "history": (3, 12, 99)})
    with pytest.raises(ValueError, match="action_scale must be > 0"):
        dataclasses.replace(spec, action_scale=0.0)


def test_camera_source_reads_a_video_file(tmp_path):
    import imageio.v2 as imageio

    from woi.deploy.real import CameraSource
    from woi.perception.service import LatestFrame

    path = tmp_path / "cam.mp4"
    with imageio.get_writer(path, fps=10, macro_block_size=8, ffmpeg_log_level="error") as w:
        for k in range(6):
            w.append_data(np.full((48, 64, 3), 40 * k, dtype=np.uint8))
    box = LatestFrame()
    cam = CameraSource(str(path), box, loop_file=False).start()
    cam._thread.join(timeout=20)
    cam.stop()
    assert cam.error == "" and cam.frames == 6
    frame = box.get()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and abs(int(frame.mean()) - 200) < 10


# ---------------------------------------------------------------------------- the real-robot wiring
def _sdk_available() -> bool:
    from woi.deploy.unitree_bridge import sdk_available

    return sdk_available()


@pytest.mark.skipif(not _sdk_available(), reason="unitree_sdk2py not importable (scripts/install_unitree_sdk.sh)")
@pytest.mark.parametrize("which", ["ckpt", "shipped_paper_ckpt"])
def test_deploy_real_drives_the_loopback_fake_robot(which, request):
    """run_real against the fake G1 of deploy_helpers over loopback DDS: arm, start sequence,
    a short policy run, damping at the end — through the real message layer; the legs policy
    holds the arms and waist, the shipped 29-DoF one drives every joint."""
    from deploy_helpers import FakeG1, is_damping, poll_until

    from woi.deploy.real import RealConfig, robot_config_for, run_real
    from woi.deploy.safety import SafetyConfig

    spec, policy = load_runtime_policy(request.getfixturevalue(which), "torch")
    robot, index = robot_config_for(spec)
    tag = f"woi_real_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    # Timeouts far above the defaults: the fake robot's process stalled for 1.1-1.2 s in slow full-suite
    # runs on the 2 shared cores, and this test is about the message path, not the stale-state trip
    # (test_deploy_safety times that trip).
    cfg = RealConfig(interface="lo", domain_id=1, lowcmd_topic=f"rt/{tag}/lowcmd", lowstate_topic=f"rt/{tag}/lowstate",
                     command_source="fixed", command=(0.5, 0.0, 0.0), zero_torque_s=0.1, ramp_s=0.3, hold_s=0.2,
                     max_seconds=0.6, fixed_mu=0.4, loop_timeout=1.5, watchdog_timeout=3.0,
                     safety=SafetyConfig(state_timeout=2.0))
    fake = FakeG1(cfg.lowcmd_topic, cfg.lowstate_topic, robot.default_q + 0.02, rate_hz=200)

    try:
        # The robot streams until after the bridge closed (close() stops its own reader first).
        report = run_real(spec, policy, cfg, log=lambda *_: None)

        def damped_report():   # the bridge's closing damping commands cross DDS to another process
            rep = fake.report()
            return rep if is_damping(rep["last"]) else None

        rep = poll_until(damped_report, 3.0, period=0.05) or fake.report()
    finally:
        fake.close()
    assert report.safety_mode == "active", (report.safety_reason, report.safety_trips)
    assert (report.ended_by, report.exit_code, report.cleanup_finished) == ("time limit", 0, True)
    assert len(report.warmup_ms) == cfg.warmup_steps
    # 0.6 s of timed start sequence: 30 ticks at 50 Hz, fewer when the 2 cores starve the process (18 seen
    # beside a training run), so the count is not a timing check; the policy taking over after it is.
    assert report.start_ticks >= 5
    assert report.policy is not None and report.policy.ticks >= 10
    assert report.policy.mu_status == {"fixed": report.policy.ticks}
    assert rep["n_bad_crc"] == 0 and rep["n_cmd"] >= report.start_ticks + report.policy.ticks
    last = rep["last_stiff"]                             # the newest policy command the robot executed
    assert last["mode_machine"] == 5 and last["mode"][:29] == [1] * 29
    q = np.array(last["q"][:29])
    np.testing.assert_allclose(np.array(last["kp"])[index], spec.kp, rtol=1e-6)
    others = np.setdiff1d(np.arange(29), index)
    np.testing.assert_allclose(q[others], robot.default_q[others], atol=1e-6)   # arms/waist held
    assert len(others) == (0 if which == "shipped_paper_ckpt" else 29 - 12)
    moved = np.abs(q[index] - spec.default_joint_pos) > 1e-3                      # the policy moved its joints
    assert moved.sum() >= (20 if which == "shipped_paper_ckpt" else 6), moved
    assert np.all(q >= robot.q_min) and np.all(q <= robot.q_max)
    assert is_damping(rep["last"]), rep["last"]          # closing the bridge left the robot damping


@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_warm_up_leaves_the_runtime_as_fresh(ckpt, tmp_path_factory, backend):
    """After warm_up the runtime acts exactly as a fresh one on the same states (the throw-away steps
    leave no history, action or gait clock behind), for either backend."""
    if backend == "torch":
        spec, policy = load_runtime_policy(ckpt, "torch")
    else:
        onnx = tiny_export(tmp_path_factory)[0]
        spec, policy = RuntimeSpec.from_file(onnx), OnnxPolicy(onnx)
    robot = g1_robot_config()
    index = robot.index(spec.joint_names)
    rng = np.random.default_rng(1)
    states = []
    for k in range(4):
        rs = RobotState(q=robot.default_q + 0.05 * rng.normal(size=29), dq=rng.normal(size=29),
                        tau_est=rng.normal(size=29), quat=np.array([1.0, 0.02 * k, 0.0, 0.0]), gyro=rng.normal(size=3))
        states.append(state_from_robot(rs, index, spec.default_joint_pos, spec.kp, spec.kd, spec.effort_limit,
                                       0.02 * k))
    warmed, fresh = PolicyRuntime(spec, policy), PolicyRuntime(spec, policy)
    times = warmed.warm_up(states[3], (0.9, 0.1, -0.2), 0.2, steps=4)
    assert len(times) == 4 and all(t > 0 for t in times)
    for st in states:
        a, b = warmed.step(st, (0.5, 0.0, 0.0), 0.5), fresh.step(st, (0.5, 0.0, 0.0), 0.5)
        np.testing.assert_array_equal(a.actions, b.actions)
        for group in a.inputs:
            torch.testing.assert_close(a.inputs[group], b.inputs[group], rtol=0, atol=0)
