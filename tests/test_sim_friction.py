"""Tile friction really governs the contact: a sliding box, per-env μ in one batch, tile reporting."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from woi.assets import g1, scene
from woi.sim.mujoco_cpu import MujocoCpuBackend

G = 9.81
PRESETS = ("paper", "cpu")


# ---------------------------------------------------------------- a box sliding on the tiles
def _box_scene(preset: str, tile_mu: float, box_mu: float, box_priority: int):
    """The preset's real scene (tiles, timestep, solver) with a free 5 kg box added at y = 3 m, away
    from the robot."""
    cfg = scene.scene_config(preset)
    spec = scene.build_spec(cfg)
    body = spec.worldbody.add_body(name="box", pos=[-3.0, 3.0, 0.05])
    body.add_freejoint(name="box_free")
    body.add_geom(name="box_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.05], mass=5.0,
                  friction=[box_mu, 0.005, 0.0001], priority=box_priority, condim=3)
    model = spec.compile()
    model.geom_friction[scene.tile_geom_ids(model, cfg.tiles), 0] = tile_mu
    return model


def _stopping_deceleration(model: mujoco.MjModel, v0: float = 2.0) -> float:
    """Push the resting box to v0 along +x and return v0 / (time until it stops).

    Why the mean over the whole slide and not a slope: MuJoCo's soft contact answers an instant
    velocity change on a high-μ surface with a hop (measured: 0.7 m/s up at dt 0.005, 1.4 at 0.01 for
    v0 = 3 on μ = 1, on a plain plane as well), so v(t) has flat airborne stretches and sharp
    landings. Over the whole slide the friction impulse is still μ × the normal impulse, i.e.
    μ·m·g·T, so v0 / T is μ·g when the tile's μ is the one in force."""
    data = mujoco.MjData(model)
    dof = model.joint("box_free").dofadr[0]
    while data.time < 0.1:                        # let the box settle on the floor
        mujoco.mj_step(model, data)
    data.qvel[dof] = v0
    t0 = data.time
    while data.qvel[dof] > 0.02 * v0:
        mujoco.mj_step(model, data)
        assert data.time - t0 < 10.0, "the box never stopped"
    return v0 / (data.time - t0)


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("tile_mu", [0.1, 1.0])
def test_box_decelerates_at_tile_mu_g(preset, tile_mu):
    # box priority 1 and μ 0.6 as mjlab's feet: the tile (priority 2) must decide
    decel = _stopping_deceleration(_box_scene(preset, tile_mu, box_mu=0.6, box_priority=1))
    assert decel == pytest.approx(tile_mu * G, rel=0.10)


@pytest.mark.parametrize("preset", PRESETS)
def test_tile_mu_governs_a_grippier_foot_like_geom(preset):
    # a box with twice the tile's μ at the feet's priority still slides at the tile's μ (MuJoCo's
    # default would take the max, 2.0)
    decel = _stopping_deceleration(_box_scene(preset, tile_mu=1.0, box_mu=2.0, box_priority=1))
    assert decel == pytest.approx(1.0 * G, rel=0.10)


@pytest.mark.parametrize("preset", PRESETS)
def test_priority_is_what_decides(preset):
    # control: the same box ranked above the tile brings its own μ (0.6) onto the 0.1 tile
    decel = _stopping_deceleration(_box_scene(preset, tile_mu=0.1, box_mu=0.6, box_priority=3))
    assert decel == pytest.approx(0.6 * G, rel=0.10)


# ---------------------------------------------------------------- per-env μ in one batch
def _slide_robot(backend: MujocoCpuBackend, mus, seconds: float = 0.3) -> torch.Tensor:
    """Put every env's robot in the default pose just above the floor, moving at 1.5 m/s along x,
    with all tiles at that env's μ, hold the default PD targets; return the feet's mean xy
    displacement (the base keeps going either way: on μ = 1 the robot tips over its gripping feet)."""
    cfg = backend.cfg
    n = backend.num_envs
    ids = torch.arange(n)
    backend.set_friction(ids, torch.tensor(mus, dtype=torch.float64)[:, None].expand(n, backend.num_tiles))
    start = torch.tensor([[-1.0, 0.0, cfg.base_height]]).expand(n, 3)
    backend.reset(ids, start, torch.tensor([[1.0, 0, 0, 0]]).expand(n, 4),
                  torch.as_tensor(cfg.default_joint_pos()).expand(n, -1),
                  base_lin_vel=torch.tensor([[1.5, 0.0, 0.0]]).expand(n, 3))
    targets = torch.as_tensor(cfg.default_joint_pos()).expand(n, -1)
    feet0 = backend.state().foot_pos[:, :, :2].mean(dim=1)
    for _ in range(round(seconds / cfg.control_dt)):
        state = backend.step(targets)
    assert not state.unstable.any()
    return state.foot_pos[:, :, :2].mean(dim=1) - feet0


@pytest.mark.parametrize("preset", PRESETS)
def test_envs_with_different_mu_differ_and_match_single_env_runs(preset):
    cfg = scene.scene_config(preset)
    mus = [0.1, 1.0, 0.1, 1.0]
    batch = MujocoCpuBackend(cfg, num_envs=4)
    disp = _slide_robot(batch, mus)
    batch.close()
    # on ice the feet keep sliding (measured ~0.18 m in 0.3 s); on μ = 1 they grip (~0.05 m, most of
    # it before touch-down)
    assert disp[0, 0] > disp[1, 0] + 0.08 and disp[2, 0] > disp[3, 0] + 0.08
    assert torch.allclose(disp[0], disp[2]) and torch.allclose(disp[1], disp[3])
    for i, mu in enumerate(mus[:2]):
        single = MujocoCpuBackend(cfg, num_envs=1)
        alone = _slide_robot(single, [mu])
        single.close()
        assert torch.allclose(alone[0], disp[i], atol=1e-6), (mu, alone, disp[i])


def test_set_friction_is_per_env():
    backend = MujocoCpuBackend(scene.CPU_SCENE, num_envs=3)
    mu = torch.linspace(0.1, 1.0, backend.num_tiles)
    backend.set_friction(torch.tensor([1]), mu[None])
    assert np.allclose(backend.tile_friction(1), mu.numpy())
    assert np.allclose(backend.tile_friction(0), scene.CPU_SCENE.tiles.default_mu)
    assert np.allclose(backend.tile_friction(2), scene.CPU_SCENE.tiles.default_mu)
    backend.close()


# ---------------------------------------------------------------- which tile the feet stand on
def _foot_contact_tiles(backend: MujocoCpuBackend, env: int) -> dict[int, set[int]]:
    """For each foot (0 left, 1 right), the tile indices its geoms touch and the μ MuJoCo uses."""
    model = backend.models[env]
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, backend._state[env], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_forward(model, data)
    tile_of = {int(g): k for k, g in enumerate(backend.tile_ids)}
    feet = [model.body(b).id for b in g1.FOOT_BODIES]
    found: dict[int, set[int]] = {0: set(), 1: set()}
    for c in data.contact[:data.ncon]:
        for geom, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
            if model.geom_bodyid[geom] in feet and other in tile_of:
                foot = feet.index(model.geom_bodyid[geom])
                found[foot].add(tile_of[other])
                assert c.friction[0] == pytest.approx(model.geom_friction[other, 0])
    return found


@pytest.mark.parametrize("preset", PRESETS)
def test_feet_straddling_a_boundary_are_reported_on_their_tiles(preset):
    """Robot turned 90° so its feet lie along x on either side of the edge at x = 0 (tiles 7 | 8),
    given different μ; each foot's reported tile is the tile its contacts touch, with that tile's μ."""
    cfg = scene.scene_config(preset)
    tiles = cfg.tiles
    backend = MujocoCpuBackend(cfg, num_envs=1)
    edge = tiles.boundaries()[8]
    mu = torch.full((1, tiles.count), 0.8)
    mu[0, 7], mu[0, 8] = 0.2, 0.5
    backend.set_friction(torch.tensor([0]), mu)
    yaw = math.pi / 2
    backend.reset(torch.tensor([0]), torch.tensor([[edge, 0.0, cfg.base_height]]),
                  torch.tensor([[math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]]),
                  torch.as_tensor(cfg.default_joint_pos())[None])
    targets = torch.as_tensor(cfg.default_joint_pos())[None]
    for _ in range(round(0.3 / cfg.control_dt)):
        state = backend.step(targets)
    assert state.foot_contact.all()
    reported = tiles.tile_index(state.foot_pos[0, :, 0]).tolist()
    assert reported == [7, 8]                    # left foot at +y in the body frame → −x after the turn
    touched = _foot_contact_tiles(backend, 0)
    assert touched == {0: {7}, 1: {8}}
    assert backend.tile_friction(0)[reported].tolist() == pytest.approx([0.2, 0.5])
    backend.close()


SOLE_HALF_LENGTH = 0.1   # m: the foot capsules reach ~0.09 m fore and aft of the foot site


@pytest.mark.parametrize("preset", PRESETS)
def test_robot_stepped_across_a_boundary_is_reported_on_the_touched_tile(preset):
    """Robots placed at 13 positions from 0.3 m before to 0.3 m past the edge at x = 0 (one env each),
    standing under PD for 0.2 s: where a foot's site is farther than half a sole from the edge, the
    tile `tile_index` reports is exactly the tile the foot touches; nearer, the sole may touch either
    tile (or both), and the report is one of the two."""
    cfg = scene.scene_config(preset)
    tiles = cfg.tiles
    xs = torch.linspace(-0.3, 0.3, 13)
    n = len(xs)
    backend = MujocoCpuBackend(cfg, num_envs=n)
    ids = torch.arange(n)
    pos = torch.stack([xs, torch.zeros(n), torch.full((n,), cfg.base_height)], dim=1)
    backend.reset(ids, pos, torch.tensor([[1.0, 0, 0, 0]]).expand(n, 4),
                  torch.as_tensor(cfg.default_joint_pos()).expand(n, -1))
    targets = torch.as_tensor(cfg.default_joint_pos()).expand(n, -1)
    for _ in range(round(0.2 / cfg.control_dt)):
        state = backend.step(targets)
    edge = float(tiles.boundaries()[8])
    exact = 0
    for env in range(n):
        touched = _foot_contact_tiles(backend, env)
        for foot in (0, 1):
            x = float(state.foot_pos[env, foot, 0])
            reported = int(tiles.tile_index(x))
            assert touched[foot], f"env {env} foot {foot} is not standing"
            if abs(x - edge) > SOLE_HALF_LENGTH:
                assert touched[foot] == {reported}, (x, touched[foot], reported)
                exact += 1
            else:
                assert reported in (7, 8) and touched[foot] <= {7, 8}
    assert exact >= 16                            # both sides of the edge were checked exactly
    backend.close()
