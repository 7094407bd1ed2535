"""The G1 friction scene: presets, tiles, sensors, initial pose and PD actuators (pure MuJoCo)."""

from __future__ import annotations

import math
import re

import mujoco
import numpy as np
import pytest
import torch

from woi.assets import g1, scene

PRESETS = ("paper", "cpu", "cpu_waist")


def _model(preset: str) -> mujoco.MjModel:
    return scene.build_model(scene.scene_config(preset))


# ---------------------------------------------------------------- presets and configuration
def test_presets_actuate_29_and_12_joints():
    paper, cpu = _model("paper"), _model("cpu")
    assert paper.nu == 29 and cpu.nu == 12
    # cpu locks the upper body: those joints no longer exist, so the free joint + 12 hinges remain
    assert cpu.nq == 7 + 12 and paper.nq == 7 + 29
    assert [cpu.actuator(i).name for i in range(cpu.nu)] == [j.replace("_joint", "") for j in g1.G1_LEG_JOINTS]


def test_unknown_preset_lists_the_presets():
    with pytest.raises(ValueError, match=r"'walk'.*\['cpu', 'cpu_waist', 'paper'\]"):
        scene.scene_config("walk")


@pytest.mark.parametrize("field,value,shown", [("collision", "none", "'none'"), ("gains", "stiff", "'stiff'"),
                                               ("timestep", 0.0, "0.0"), ("foot_capsules", (0, 9), "(0, 9)"),
                                               ("actuated_joints", ("elbow",), "'elbow'")])
def test_bad_scene_config_names_the_value(field, value, shown):
    with pytest.raises(ValueError, match=re.escape(shown)):
        scene.with_overrides(scene.CPU_SCENE, **{field: value})


def test_tiles_outrank_feet_and_physics_has_no_meshes():
    cfg = scene.PAPER_SCENE
    model = _model("paper")
    tiles = scene.tile_geom_ids(model, cfg.tiles)
    assert len(tiles) == cfg.tiles.count
    feet = [i for i in range(model.ngeom) if scene._foot_capsule_number(model.geom(i).name)]
    assert len(feet) == 14
    # MuJoCo uses the higher-priority geom's friction: the tile's μ must win against every foot capsule
    assert model.geom_priority[tiles].min() > model.geom_priority[feet].max()
    assert not (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH).any() and model.nmesh == 0
    visual = scene.build_model(cfg, visual=True)
    assert visual.nmesh > 0


def test_cpu_preset_collides_with_two_capsules_per_foot_only():
    model = _model("cpu")
    colliding = [model.geom(i).name for i in range(model.ngeom)
                 if model.geom_conaffinity[i] and not model.geom(i).name.startswith(scene.TILE_PREFIX)]
    assert sorted(colliding) == sorted(f"{s}_foot{k}_collision" for s in ("left", "right") for k in (2, 6))


def test_tile_index_matches_boundaries_numpy_and_torch():
    tiles = scene.TileConfig()
    edges = tiles.boundaries()
    assert edges[0] == tiles.x_start and np.allclose(np.diff(edges), tiles.length)
    x = np.array([edges[3] - 1e-6, edges[3] + 1e-6, edges[0] - 5.0, edges[-1] + 5.0])
    assert tiles.tile_index(x).tolist() == [2, 3, 0, tiles.count - 1]
    assert tiles.tile_index(torch.tensor(x)).tolist() == [2, 3, 0, tiles.count - 1]
    # the tile geoms lie exactly where tile_index says they are
    model = _model("cpu")
    centres = model.geom_pos[scene.tile_geom_ids(model, tiles), 0]
    assert tiles.tile_index(centres).tolist() == list(range(tiles.count))


# ---------------------------------------------------------------- initial pose
@pytest.mark.parametrize("preset", PRESETS)
def test_default_pose_starts_just_above_the_floor(preset):
    """At qpos0 the soles must not start inside the floor (mjlab's 0.76 m put them 3.2 cm in)."""
    model = _model(preset)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for site in g1.FOOT_SITES:
        assert 0.0 < data.site(site).xpos[2] < 0.02
    robot_floor = [c for c in data.contact[:data.ncon]
                   if model.geom(c.geom1).name.startswith(scene.TILE_PREFIX)
                   or model.geom(c.geom2).name.startswith(scene.TILE_PREFIX)]
    assert all(c.dist > 0 for c in robot_floor)


# ---------------------------------------------------------------- PD actuators, pelvis held
def _held_model(preset: str, gravity: bool) -> tuple[mujoco.MjModel, scene.SceneConfig]:
    """The scene with the free joint removed and the pelvis raised: the pelvis is welded to the world
    with the feet in the air (as unitree_mujoco's elastic band holds the robot at start)."""
    cfg = scene.scene_config(preset)
    spec = scene.build_spec(cfg)
    free = [j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
    assert len(free) == 1
    spec.delete(free[0])
    spec.body(g1.BASE_BODY).pos = [0.0, 0.0, 1.2]
    model = spec.compile()
    if not gravity:
        model.opt.gravity[:] = 0.0
    return model, cfg


def _step_response(preset: str, gravity: bool, seconds: float):
    model, cfg = _held_model(preset, gravity)
    data = mujoco.MjData(model)
    q0 = cfg.default_joint_pos()
    adr = np.array([model.joint(n).qposadr[0] for n in cfg.actuated_joints])
    # +0.2 rad, mirrored on the right side's roll/yaw joints so that both arms and legs move away from
    # the body (a right arm rolled inward hits the torso: self-collision, not the PD, would stop it)
    sign = np.array([-1.0 if n.startswith("right") and ("roll" in n or "yaw" in n) else 1.0
                     for n in cfg.actuated_joints])
    target = q0 + 0.2 * sign
    lo, hi = model.jnt_range[[model.joint(n).id for n in cfg.actuated_joints]].T
    assert ((target > lo) & (target < hi)).all()
    data.qpos[adr] = q0
    data.ctrl[:] = target
    first_reach = np.full(len(adr), np.inf)
    while data.time < seconds - 1e-9:
        mujoco.mj_step(model, data)
        close = np.abs(data.qpos[adr] - target) < 0.05
        first_reach[close & np.isinf(first_reach)] = data.time
    mujoco.mj_forward(model, data)
    return model, cfg, data, adr, target, first_reach


@pytest.mark.parametrize("preset", PRESETS)
def test_pd_reaches_a_step_target_within_half_a_second(preset):
    """Without gravity (the PD alone), every actuated joint comes within 0.05 rad of a 0.2 rad step in
    0.5 s, in both presets' gains and timesteps."""
    *_, first_reach = _step_response(preset, gravity=False, seconds=0.5)
    assert (first_reach <= 0.5).all(), first_reach


def test_cpu_gains_reach_the_step_under_gravity():
    """unitree_rl_gym's leg gains are stiff enough to reach the step with gravity on and settle there."""
    _, _, data, adr, target, first_reach = _step_response("cpu", gravity=True, seconds=2.0)
    assert (first_reach <= 0.5).all(), first_reach
    assert np.abs(data.qpos[adr] - target).max() < 0.05


@pytest.mark.parametrize("preset", PRESETS)
def test_pd_settles_where_its_stiffness_balances_gravity(preset):
    """With gravity, a held joint settles at target − τ_gravity / kp: the actuator is a spring of
    stiffness kp (mjlab's soft 10 Hz gains sag up to ~0.35 rad at the waist and shoulders; standing
    is the policy's job, which learns offsets)."""
    model, cfg, data, adr, target, _ = _step_response(preset, gravity=True, seconds=3.0)
    kp = np.array([g1.joint_spec(n, cfg.gains).kp for n in cfg.actuated_joints])
    dof = [model.joint(n).dofadr[0] for n in cfg.actuated_joints]
    assert np.abs(data.qvel).max() < 0.1                           # settled
    # the load the actuator carries: gravity, less what a joint limit takes (the paper preset's waist
    # roll sags onto its 0.52 rad limit)
    load = data.qfrc_bias[dof] - data.qfrc_constraint[dof]
    predicted = target - load / kp
    assert np.abs(data.qpos[adr] - predicted).max() < 0.01
    if preset == "paper":
        assert np.abs(data.qpos[adr] - target).max() > 0.1          # the sag is real, not hidden


def test_actuator_gains_follow_the_sources():
    # mjlab: kp = armature · (2π·10 Hz)², kd = 2·2·armature·ω; unitree_rl_gym: knee 150 / 4
    knee = g1.joint_spec("left_knee_joint", "mjlab")
    omega = 2 * math.pi * 10
    assert knee.kp == pytest.approx(knee.armature * omega**2)
    assert knee.kd == pytest.approx(4 * knee.armature * omega)
    assert g1.joint_spec("left_knee_joint", "unitree_rl_gym").kp == 150.0
    model = _model("cpu")
    act = model.actuator("left_knee")
    assert act.gainprm[0] == 150.0 and act.biasprm[1] == -150.0 and act.biasprm[2] == -4.0
    assert act.forcerange.tolist() == [-139.0, 139.0]


