"""Where things are in a compiled friction scene: the actuated joints' qpos/qvel addresses, the
sensor slices, the tile geoms and the joints' nominal PD gains — read once from the MjModel and
shared by every backend and the sim2sim loop."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from woi.assets import g1, scene
from woi.assets.scene import SceneConfig


@dataclass(frozen=True)
class ModelLayout:
    joint_names: tuple[str, ...]
    qpos_adr: np.ndarray          # (J,) into qpos
    qvel_adr: np.ndarray          # (J,) into qvel
    joint_range: np.ndarray       # (J, 2)
    nominal_kp: np.ndarray        # (J,)
    nominal_kd: np.ndarray        # (J,)
    effort_limit: np.ndarray      # (J,)
    tile_ids: np.ndarray          # (num_tiles,) geom ids
    foot_force: tuple[slice, ...]  # per foot: found + net force (4 values)
    foot_pos: tuple[slice, ...]
    foot_vel: tuple[slice, ...]
    bad_contact: tuple[int, ...]   # "found" entries of the termination bodies' contact sensors

    @classmethod
    def of(cls, model: mujoco.MjModel, cfg: SceneConfig) -> ModelLayout:
        def sens(name: str) -> slice:
            s = model.sensor(name)
            return slice(int(s.adr[0]), int(s.adr[0] + s.dim[0]))

        names = tuple(cfg.actuated_joints)
        specs = [g1.joint_spec(j, cfg.gains) for j in names]
        return cls(
            joint_names=names,
            qpos_adr=np.array([model.joint(j).qposadr[0] for j in names]),
            qvel_adr=np.array([model.joint(j).dofadr[0] for j in names]),
            joint_range=model.jnt_range[[model.joint(j).id for j in names]].copy(),
            nominal_kp=np.array([s.kp for s in specs]),
            nominal_kd=np.array([s.kd for s in specs]),
            effort_limit=np.array([s.effort_limit for s in specs]),
            tile_ids=scene.tile_geom_ids(model, cfg.tiles),
            foot_force=tuple(sens(n) for n in scene.FOOT_FORCE),
            foot_pos=tuple(sens(n) for n in scene.FOOT_POS),
            foot_vel=tuple(sens(n) for n in scene.FOOT_VEL),
            bad_contact=tuple(sens(f"{b}_contact").start for b in scene.TERMINATION_CONTACT_BODIES),
        )
