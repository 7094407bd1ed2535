"""MuJoCo Warp: all N envs as the `nworld` worlds of one mujoco_warp model, stepped by Warp kernels on a
GPU (or, slowly, on Warp's CPU device, which is what the parity test uses).

Same SimState semantics as the native backend (woi.sim.mujoco_cpu), so the env cannot tell them apart:
base pose/velocities and joints come from qpos/qvel after the step, joint torque from the PD law at
that state, foot positions/velocities/contact forces from the model's sensors as computed during the
last substep (mujoco_warp's `step` runs forward, and so the sensors, before it integrates, exactly as
rollout records them), and envs whose step blew up are flagged `unstable` and keep their last good
state until the env resets them.

Per-env model parameters (tile friction, PD gains, body mass) are model fields that mujoco_warp
stores with a leading world dimension of 1 and broadcasts; `put_model(batch_sizes=...)` gives those
fields one row per world instead, and we write each env's row in place. Writing in place matters: a
captured CUDA graph holds the arrays' addresses, so replacing an array would be silently ignored.

State reads are zero-copy torch views of the Warp arrays (`wp.to_torch`); the hot path makes no host
copies. On CUDA the torch ops that touch those views run on Warp's stream, and torch's current stream
waits on it (an event, not a host sync) before the returned tensors are used.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from woi.assets import scene
from woi.assets.scene import SceneConfig
from woi.sim.base import MAX_JOINT_SPEED, MU_RANGE, Backend, SimState
from woi.sim.layout import ModelLayout

# Model fields that get one row per world: what set_friction / set_gains / set_body_mass write.
BATCHED_FIELDS = ("geom_friction", "actuator_gainprm", "actuator_biasprm", "body_mass", "body_inertia",
                  "body_ipos")


def _import_warp():
    """warp and mujoco_warp, imported only when this backend is built (they are an optional extra)."""
    try:
        import mujoco_warp as mjw  # noqa: PLC0415
        import warp as wp  # noqa: PLC0415
    except ImportError as e:
        raise ImportError(
            "the 'mujoco_warp' backend needs the warp-lang and mujoco-warp packages "
            f"(tested: warp-lang 1.19.0, mujoco-warp 3.11.0; `pip install mujoco-warp`): {e}") from e
    # Warp prints a line per module it loads or compiles (hundreds for mujoco_warp); keep logs readable.
    wp.config.quiet = True
    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    return wp, mjw


@dataclass(frozen=True)
class WarpConfig:
    """Buffer sizes of the batched data. mujoco_warp allocates contacts and constraint rows up front:
    `nconmax` contacts per world on average (the pool is shared: nworld·nconmax in all) and at most
    `njmax` constraint rows in any world. A standing G1 has 16 foot contacts (cpu scene) and each
    condim-3 pyramidal contact takes 4 rows; the paper scene's 14 foot capsules and self-collisions
    need more. Overflows are reported by `MujocoWarpBackend.overflow()`."""

    nconmax: int = 96
    njmax: int = 512
    cuda_graph: bool = True      # capture the decimation substeps as one CUDA graph (CUDA + mempool only)

    def __post_init__(self) -> None:
        if self.nconmax < 1 or self.njmax < 1:
            raise ValueError(f"WarpConfig.nconmax/njmax must be >= 1, got {self.nconmax}, {self.njmax}")


def default_device() -> str:
    """CUDA when torch sees a GPU (under torchrun, the rank's own GPU: cuda:LOCAL_RANK), else CPU."""
    if not torch.cuda.is_available():
        return "cpu"
    return f"cuda:{int(os.environ.get('LOCAL_RANK', '0')) % torch.cuda.device_count()}"


def _torch_device(device: str | torch.device) -> torch.device:
    d = torch.device(device)
    if d.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda[:k]', got {str(device)!r}")
    if d.type == "cuda" and d.index is None:
        d = torch.device("cuda", torch.cuda.current_device())
    return d


class MujocoWarpBackend(Backend):
    def __init__(self, cfg: SceneConfig, num_envs: int, device: str | torch.device | None = None,
                 sim_device: str | torch.device | None = None, warp_cfg: WarpConfig | None = None,
                 nthread: int | None = None) -> None:
        """`sim_device`: where Warp steps, "cpu" (Warp's CPU device) or "cuda[:k]"; default CUDA when
        torch sees one. `device`: where the SimState tensors live and inputs are read, as for the native
        backend; default `sim_device`, which makes the state zero-copy views. A CPU-resident env on a
        GPU machine passes device="cpu" and pays one device-to-host copy of the state per step.
        `nthread` is accepted for the env's factory call and ignored (Warp schedules its own threads)."""
        del nthread
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        wp, mjw = _import_warp()
        self._wp, self._mjw = wp, mjw
        self.cfg = cfg
        self.warp_cfg = warp_cfg or WarpConfig()
        self.num_envs = num_envs
        self.sim_device = _torch_device(sim_device or default_device())
        self.device = _torch_device(device or self.sim_device)
        self._dev = self.sim_device     # where every internal tensor lives
        self._pack_state = self.device != self._dev
        wp.init()
        self.wp_device = wp.get_device(str(self.sim_device))

        self.base_model = scene.build_model(cfg, visual=False)
        m = self.base_model
        self.num_joints = m.nu
        layout = self.layout = ModelLayout.of(m, cfg)
        self.joint_names = layout.joint_names
        qpos_adr, qvel_adr = layout.qpos_adr, layout.qvel_adr
        self.tile_ids = layout.tile_ids
        self.num_tiles = len(self.tile_ids)
        self._foot_force, self._foot_pos, self._foot_vel = layout.foot_force, layout.foot_pos, layout.foot_vel
        self._bad_contact = list(layout.bad_contact)

        self.effort_limit = layout.effort_limit
        self.joint_range = layout.joint_range
        tt = lambda x, dtype=torch.float32: torch.as_tensor(np.asarray(x), dtype=dtype, device=self._dev)  # noqa: E731
        self.nominal_kp = tt(layout.nominal_kp)
        self.nominal_kd = tt(layout.nominal_kd)
        self._effort = tt(self.effort_limit)
        self.kp = self.nominal_kp.repeat(num_envs, 1)
        self.kd = self.nominal_kd.repeat(num_envs, 1)
        self._qpos_adr = tt(qpos_adr, torch.long)
        self._qvel_adr = tt(qvel_adr, torch.long)
        self._tile_ids_t = tt(self.tile_ids, torch.long)
        self._qpos0 = tt(m.qpos0)

        data = mujoco.MjData(m)
        mujoco.mj_forward(m, data)
        with wp.ScopedDevice(self.wp_device):
            self.wm = mjw.put_model(m, batch_sizes={f: num_envs for f in BATCHED_FIELDS})
            self.wd = mjw.put_data(m, data, nworld=num_envs, nconmax=self.warp_cfg.nconmax,
                                   njmax=self.warp_cfg.njmax)
            self._reset_mask_wp = wp.zeros(num_envs, dtype=bool)
        self._naconmax = num_envs * self.warp_cfg.nconmax

        # Zero-copy torch views of the Warp arrays (writes through them change the simulation).
        v = wp.to_torch
        self._qpos, self._qvel, self._time = v(self.wd.qpos), v(self.wd.qvel), v(self.wd.time)
        self._ctrl, self._sensordata = v(self.wd.ctrl), v(self.wd.sensordata)
        self._warmstart = v(self.wd.qacc_warmstart)
        self._reset_mask = v(self._reset_mask_wp)
        self._geom_friction = v(self.wm.geom_friction)          # (N, ngeom, 3)
        self._gainprm = v(self.wm.actuator_gainprm)             # (N, nu, 10)
        self._biasprm = v(self.wm.actuator_biasprm)
        self._body_mass = v(self.wm.body_mass)                  # (N, nbody)
        self._body_inertia = v(self.wm.body_inertia)            # (N, nbody, 3)
        self._body_ipos = v(self.wm.body_ipos)

        # The last good state (what unstable envs fall back to) and the PD targets being held.
        self._targets = tt(cfg.default_joint_pos()).repeat(num_envs, 1)
        self._unstable = torch.zeros(num_envs, dtype=torch.bool, device=self._dev)
        self._sens = self._sensordata.clone()

        self._stream = None
        if self._dev.type == "cuda":
            self._stream = torch.cuda.ExternalStream(wp.get_stream(self.wp_device).cuda_stream,
                                                     device=self._dev)
        self._graph = None
        if self._dev.type == "cuda" and self.warp_cfg.cuda_graph and wp.is_mempool_enabled(self.wp_device):
            self._capture_graph()

    # ------------------------------------------------------------------ warp plumbing
    @contextlib.contextmanager
    def _on_warp_stream(self):
        """Run torch ops on Warp's stream (ordered with its kernels); afterwards torch's current stream
        waits for it, so callers see finished results without a host sync."""
        if self._stream is None:
            with self._wp.ScopedDevice(self.wp_device):
                yield
            return
        caller = torch.cuda.current_stream(self._dev)
        self._stream.wait_stream(caller)
        with torch.cuda.stream(self._stream), self._wp.ScopedDevice(self.wp_device):
            yield
        caller.wait_stream(self._stream)

    def _substeps(self) -> None:
        for _ in range(self.cfg.decimation):
            self._mjw.step(self.wm, self.wd)

    def _capture_graph(self) -> None:
        wp = self._wp
        with wp.ScopedDevice(self.wp_device):
            self._substeps()            # compile the kernels outside the capture
            with wp.ScopedCapture() as capture:
                self._substeps()
            self._graph = capture.graph
        # The two runs above moved every world on; put them back to the initial state.
        self.reset(torch.arange(self.num_envs, device=self._dev),
                   self._qpos0[0:3].repeat(self.num_envs, 1), self._qpos0[3:7].repeat(self.num_envs, 1),
                   self._qpos0[self._qpos_adr].repeat(self.num_envs, 1))

    def overflow(self) -> dict[str, bool]:
        """Whether the contact pool overflowed on the last step (then contacts were dropped and the
        physics is wrong: raise WarpConfig.nconmax). Reads device memory: call it off the hot path."""
        nacon = int(self.wd.nacon.numpy()[0])
        nefc = self.wd.nefc.numpy()
        return {"contacts": nacon > self._naconmax, "constraints": bool((nefc > self.warp_cfg.njmax).any()),
                "nacon": nacon, "max_nefc": int(nefc.max())}

    # ------------------------------------------------------------------ inputs
    def _ids(self, env_ids) -> torch.Tensor:
        ids = torch.as_tensor(env_ids).detach().to(self._dev, torch.long).reshape(-1)
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.num_envs):
            raise IndexError(f"env ids must be in [0, {self.num_envs}), got {int(ids.min())}..{int(ids.max())}")
        return ids

    def _t(self, x) -> torch.Tensor:
        return torch.as_tensor(x).detach().to(self._dev, torch.float32)

    def set_friction(self, env_ids, tile_mu) -> None:
        ids = self._ids(env_ids)
        mu = self._t(tile_mu).reshape(len(ids), -1)
        if mu.shape[1] != self.num_tiles:
            raise ValueError(f"tile_mu must have {self.num_tiles} tiles per env, got shape {tuple(mu.shape)}")
        bad = ~torch.isfinite(mu) | (mu < MU_RANGE[0]) | (mu > MU_RANGE[1])
        if bad.any():
            raise ValueError(f"friction μ must be in [{MU_RANGE[0]}, {MU_RANGE[1]}], got {float(mu[bad][0])}")
        with self._on_warp_stream():
            self._geom_friction[ids[:, None], self._tile_ids_t[None, :], 0] = mu

    def tile_friction(self, env_id: int) -> np.ndarray:
        return self._geom_friction[env_id, self._tile_ids_t, 0].double().cpu().numpy()

    def set_gains(self, env_ids, kp_scale, kd_scale) -> None:
        """Scale each env's PD gains (motor-strength randomisation): scales are (n, J) or (n, 1)."""
        ids = self._ids(env_ids)
        n = len(ids)
        kp = (self.nominal_kp * self._t(kp_scale).reshape(n, -1)).expand(n, self.num_joints)
        kd = (self.nominal_kd * self._t(kd_scale).reshape(n, -1)).expand(n, self.num_joints)
        with self._on_warp_stream():
            self._gainprm[ids, :, 0] = kp
            self._biasprm[ids, :, 1] = -kp
            self._biasprm[ids, :, 2] = -kd
            self.kp[ids], self.kd[ids] = kp, kd

    def set_body_mass(self, env_ids, body: str, added_mass, com_shift=None) -> None:
        """Add mass (n,) and shift the centre of mass (n, 3) of one body per env."""
        ids = self._ids(env_ids)
        bid = self.base_model.body(body).id
        added = self._t(added_mass).reshape(-1)
        shift = torch.zeros(len(ids), 3, device=self._dev) if com_shift is None else self._t(com_shift).reshape(-1, 3)
        nominal = float(self.base_model.body_mass[bid])
        inertia = self._t(self.base_model.body_inertia[bid])
        ipos = self._t(self.base_model.body_ipos[bid])
        with self._on_warp_stream():
            self._body_mass[ids, bid] = nominal + added
            self._body_inertia[ids, bid] = inertia * ((nominal + added) / nominal)[:, None]
            self._body_ipos[ids, bid] = ipos + shift

    def reset(self, env_ids, base_pos, base_quat, joint_pos, base_lin_vel=None, base_ang_vel=None,
              joint_vel=None) -> None:
        ids = self._ids(env_ids)
        n = len(ids)
        if n == 0:
            return
        qpos = self._qpos0.repeat(n, 1)
        qvel = torch.zeros(n, self.base_model.nv, device=self._dev)
        qpos[:, 0:3] = self._t(base_pos).reshape(n, 3)
        quat = self._t(base_quat).reshape(n, 4)
        qpos[:, 3:7] = quat / quat.norm(dim=1, keepdim=True)
        qpos[:, self._qpos_adr] = self._t(joint_pos).reshape(n, self.num_joints)
        if base_lin_vel is not None:
            qvel[:, 0:3] = self._t(base_lin_vel).reshape(n, 3)
        if base_ang_vel is not None:
            qvel[:, 3:6] = self._t(base_ang_vel).reshape(n, 3)
        if joint_vel is not None:
            qvel[:, self._qvel_adr] = self._t(joint_vel).reshape(n, self.num_joints)
        if not (torch.isfinite(qpos).all() and torch.isfinite(qvel).all()):
            raise ValueError("reset state contains NaN or inf")
        with self._on_warp_stream():
            self._reset_mask.zero_()
            self._reset_mask[ids] = True
            self._mjw.reset_data(self.wm, self.wd, reset=self._reset_mask_wp)
            self._qpos[ids] = qpos
            self._qvel[ids] = qvel
            # forward runs on every world; only the reset ones take its sensors, the others keep
            # those of their last substep (as the native backend does).
            self._mjw.forward(self.wm, self.wd)
            self._sens[ids] = self._sensordata[ids]
            self._targets[ids] = qpos[:, self._qpos_adr]
            self._unstable[ids] = False

    def push(self, env_ids, delta_lin_vel) -> None:
        ids = self._ids(env_ids)
        with self._on_warp_stream():
            self._qvel[ids, 0:3] += self._t(delta_lin_vel).reshape(len(ids), 3)

    # ------------------------------------------------------------------ stepping
    def step(self, targets) -> SimState:
        t = self._t(targets)
        if t.shape != (self.num_envs, self.num_joints):
            raise ValueError(f"targets must have shape ({self.num_envs}, {self.num_joints}), got {tuple(t.shape)}")
        with self._on_warp_stream():
            bad_input = ~torch.isfinite(t).all(dim=1)
            t = torch.where(bad_input[:, None], self._targets, t)   # a NaN action holds the previous targets
            self._targets.copy_(t)
            self._ctrl.copy_(t)
            good_qpos, good_qvel, good_time = self._qpos.clone(), self._qvel.clone(), self._time.clone()
            if self._graph is not None:
                self._wp.capture_launch(self._graph)
            else:
                self._substeps()
            expected_time = good_time + self.cfg.decimation * self.cfg.timestep
            unstable = (~torch.isfinite(self._qpos).all(dim=1) | ~torch.isfinite(self._qvel).all(dim=1)
                        | ~torch.isfinite(self._sensordata).all(dim=1)
                        | ((self._time - expected_time).abs() > 0.5 * self.cfg.timestep)
                        | (torch.nan_to_num(self._qvel, nan=torch.inf).abs() > MAX_JOINT_SPEED).any(dim=1)
                        | bad_input)
            # Unstable worlds go back to their last good state (and a clean solver warm start, which
            # may hold NaN) until the env resets them; the others take this step's sensors.
            u = unstable[:, None]
            self._qpos.copy_(torch.where(u, good_qpos, self._qpos))
            self._qvel.copy_(torch.where(u, good_qvel, self._qvel))
            self._time.copy_(torch.where(unstable, good_time, self._time))
            self._warmstart.masked_fill_(u, 0.0)
            self._sens.copy_(torch.where(u, self._sens, self._sensordata))
            self._unstable = unstable
        return self.state()

    # ------------------------------------------------------------------ outputs
    def state(self) -> SimState:
        # Pure torch on the caller's stream: every block that ran Warp ended with the caller waiting
        # for Warp's stream, and the next block starts with Warp's stream waiting for the caller, so
        # the views are safe to read here and the outputs belong to the caller's stream.
        qpos, qvel, sens = self._qpos, self._qvel, self._sens
        q, qd = qpos[:, self._qpos_adr], qvel[:, self._qvel_adr]
        demand = self.kp * (self._targets - q) - self.kd * qd
        torque = torch.maximum(torch.minimum(demand, self._effort), -self._effort)
        foot_raw = torch.stack([sens[:, sl] for sl in self._foot_force], dim=1)   # (N, F, 4): found, force
        # Free-joint qvel[3:6] is the angular velocity in the body frame: what the pelvis IMU measures.
        fields = dict(
            base_pos=qpos[:, 0:3],
            base_quat=qpos[:, 3:7],
            base_lin_vel=qvel[:, 0:3],
            base_ang_vel=qvel[:, 3:6],
            joint_pos=q,
            joint_vel=qd,
            joint_torque=torque,
            joint_torque_demand=demand,
            foot_pos=torch.stack([sens[:, sl] for sl in self._foot_pos], dim=1),
            foot_vel=torch.stack([sens[:, sl] for sl in self._foot_vel], dim=1),
            foot_force=-foot_raw[..., 1:4],   # the sensor reports the foot's force on the floor
            foot_contact=foot_raw[..., 0] > 0,
            bad_contact=(sens[:, self._bad_contact] > 0).any(dim=1),
            unstable=self._unstable,
            time=self._time,
        )
        if not self._pack_state:
            return SimState(**{k: v.clone() for k, v in fields.items()})
        # Another device (a CPU env on a GPU machine): one packed copy rather than fifteen.
        flat = [v.reshape(self.num_envs, -1).float() for v in fields.values()]
        packed = torch.cat(flat, dim=1).to(self.device)
        out, start = {}, 0
        for (k, v), f in zip(fields.items(), flat):
            part = packed[:, start:start + f.shape[1]].reshape(v.shape)
            out[k] = part > 0.5 if v.dtype == torch.bool else part
            start += f.shape[1]
        return SimState(**out)
