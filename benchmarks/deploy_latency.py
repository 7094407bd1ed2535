"""Deployment latency on this CPU: policy inference (torch vs ONNX Runtime, batch 1), the whole
control step (observations + inference), and the tick jitter of the 50 Hz loop. Prints JSON.

Measured in one run, each against a reference from the same run:
  inference   torch (LoadedPolicy.act, the eval path) = reference; the traced export module in
              torch; ONNX Runtime on the exported model (1 intra-op thread). Rounds alternate the
              three so a change of machine load hits all of them; per-call times in µs.
              ratio = ONNX / torch-act.
  step        PolicyRuntime.step (obs from a RobotState + inference) with each backend.
  jitter      FixedRateLoop at the policy's rate (50 Hz) for `ticks` ticks:
                idle       — nothing but the wait (reference),
                runtime    — the on-robot tick: RobotState → SimState → runtime.step (ONNX) → a
                             29-motor JointCommand through the safety layer,
                sim2sim    — the real-time sim2sim tick: full-fidelity MuJoCo (dt 0.005 × 4)
                             + runtime.step, no camera;
              |wake − deadline| mean / p50 / p99 / max in ms, late ticks; ratio = p99 / idle p99.

  python benchmarks/deploy_latency.py [--checkpoint CKPT] [--quick]

Without --checkpoint it uses src/woi/checkpoints/cpu_woi.pt, or, if that is absent, trains a
one-iteration cpu/woi policy in a temp folder (the same network: latency does not depend on weights).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tqdm import tqdm

import woi.sim.render  # noqa: F401 — GL backend before mujoco (sim2sim shares the model code)
from woi.deploy.rate import FixedRateLoop, RateConfig
from woi.deploy.real import RealRobot, robot_config_for
from woi.deploy.robot_config import RobotState
from woi.deploy.runtime import OnnxPolicy, PolicyRuntime, RuntimeSpec, TorchPolicy, state_from_robot
from woi.deploy.safety import SafetyLayer
from woi.rl.export import DeployActor, export_policy, random_inputs
from woi.rl.policy import load_policy

SHIPPED = Path(__file__).resolve().parents[1] / "src/woi/checkpoints/cpu_woi.pt"


def _checkpoint(arg: str | None, tmp: Path) -> tuple[Path, str]:
    if arg:
        return Path(arg), "given"
    if SHIPPED.exists():
        return SHIPPED, "shipped"
    from woi.configs.presets import experiment  # noqa: PLC0415
    from woi.rl.trainer import Trainer  # noqa: PLC0415

    exp = experiment("cpu", "woi")
    exp.env.num_envs, exp.train.num_steps_per_env, exp.train.save_interval = 8, 4, 1
    Trainer(exp, tmp / "run", quiet=True).learn(1)
    return tmp / "run/checkpoints/latest.pt", "untrained (1 iteration; same network)"


def _stats_us(samples: list[float]) -> dict:
    a = np.asarray(samples) * 1e6
    return {"mean_us": float(a.mean()), "p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "min_us": float(a.min()), "n": int(a.size)}


def bench_inference(policy, onnx: OnnxPolicy, meta: dict, calls: int, rounds: int) -> dict:
    x = random_inputs(meta, 1, seed=0)
    xt = {k: torch.from_numpy(v) for k, v in x.items()}
    td = TensorDict(xt, batch_size=[1])
    module = DeployActor(policy.actor)
    names = module.input_names
    traced = torch.jit.trace(module, tuple(xt[n] for n in names), check_trace=False)
    fns = {
        "torch_act": lambda: policy.act(td),
        "torch_traced": lambda: traced(*(xt[n] for n in names)),
        "onnxruntime": lambda: onnx.session.run(None, x),
    }
    times = {k: [] for k in fns}
    with torch.inference_mode():
        for fn in fns.values():        # warm-up
            for _ in range(20):
                fn()
        for _ in tqdm(range(rounds), desc="inference", leave=False):
            for name, fn in fns.items():
                for _ in range(calls // rounds):
                    t0 = time.perf_counter()
                    fn()
                    times[name].append(time.perf_counter() - t0)
    out = {k: _stats_us(v) for k, v in times.items()}
    ref = out["torch_act"]["p50_us"]
    out["ratio_onnx_to_torch_p50"] = out["onnxruntime"]["p50_us"] / ref
    out["ratio_traced_to_torch_p50"] = out["torch_traced"]["p50_us"] / ref
    return out


def _robot_states(spec: RuntimeSpec, n: int, seed: int = 0) -> list[RobotState]:
    robot, _ = robot_config_for(spec)
    rng = np.random.default_rng(seed)
    return [RobotState(q=robot.default_q + 0.03 * rng.normal(size=29), dq=0.5 * rng.normal(size=29),
                       tau_est=3 * rng.normal(size=29), quat=np.array([1.0, 0.0, 0.0, 0.0]),
                       gyro=0.1 * rng.normal(size=3), stamp=0.0) for _ in range(n)]


def bench_step(spec: RuntimeSpec, backends: dict, steps: int) -> dict:
    robot, index = robot_config_for(spec)
    states = _robot_states(spec, 64)
    out = {}
    for name, backend in backends.items():
        rt = PolicyRuntime(spec, backend)
        times = []
        for k in range(steps):
            s = state_from_robot(states[k % len(states)], index, rt.targets, spec.kp, spec.kd, spec.effort_limit)
            t0 = time.perf_counter()
            rt.step(s, np.array([1.0, 0.0, 0.0]), 0.5)
            times.append(time.perf_counter() - t0)
        out[name] = _stats_us(times[10:])
    out["ratio_onnx_to_torch_p50"] = out["onnx"]["p50_us"] / out["torch"]["p50_us"]
    return out


class _LoopbackBridge:
    """Holds the newest state and the last command in memory: the runtime tick of `woi deploy real`
    without DDS (the message layer's cost is not what this measures)."""

    def __init__(self, state: RobotState):
        self.state, self.sent = state, None
        self.loop_watchdog_tripped = False

    def latest(self) -> RobotState:
        self.state.stamp = time.monotonic()
        return self.state

    def send(self, cmd) -> bool:
        self.sent = cmd
        return True


def bench_jitter(spec: RuntimeSpec, onnx: OnnxPolicy, ticks: int, scene_cfg) -> dict:
    rate = RateConfig(hz=1.0 / spec.control_dt)
    out = {}

    def run(name: str, work) -> None:
        loop = FixedRateLoop(rate)
        compute = []
        print(f"jitter {name}: {ticks} ticks ({ticks * rate.period:.0f} s)...", file=sys.stderr, flush=True)
        loop.start()
        for _ in range(ticks):   # no progress bar inside the timed loop
            t0 = time.perf_counter()
            work()
            compute.append(time.perf_counter() - t0)
            loop.wait()
        st = loop.stats().as_dict()
        out[name] = {"ticks": st["ticks"], "late_ticks": st["overruns"], "skipped": st["skipped"],
                     "jitter_mean_ms": 1e3 * st["mean"], "jitter_p50_ms": 1e3 * st["p50"],
                     "jitter_p99_ms": 1e3 * st["p99"], "jitter_max_ms": 1e3 * st["max"],
                     "work_mean_ms": 1e3 * float(np.mean(compute)),
                     "work_p99_ms": 1e3 * float(np.percentile(compute, 99))}

    run("idle", lambda: None)

    # The real-robot tick, minus DDS: safety check, observations, ONNX, 29-motor command, safety filter.
    robot_cfg, index = robot_config_for(spec)
    bridge = _LoopbackBridge(_robot_states(spec, 1)[0])
    safety = SafetyLayer(robot_cfg)
    safety.arm(bridge.latest())
    real = RealRobot(bridge, safety, spec, robot_cfg, index)
    rt = PolicyRuntime(spec, onnx)
    command = np.array([1.0, 0.0, 0.0])
    run("runtime", lambda: real.send(rt.step(real.read(), command, 0.5).targets))

    # The real-time sim2sim tick without the camera: full-fidelity physics + the same runtime.
    from woi.deploy.sim2sim import SimRobot, full_fidelity  # noqa: PLC0415

    sim = SimRobot(full_fidelity(scene_cfg), sensor_noise=None)
    rt2 = PolicyRuntime(spec, onnx)
    run("sim2sim", lambda: sim.send(rt2.step(sim.read(), command, 0.5).targets))
    sim.close()
    idle = out["idle"]["jitter_p99_ms"]
    for name in ("runtime", "sim2sim"):
        out[name]["ratio_p99_to_idle"] = out[name]["jitter_p99_ms"] / idle if idle > 0 else float("nan")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--calls", type=int, default=3000, help="inference calls per backend")
    ap.add_argument("--ticks", type=int, default=500, help="50 Hz ticks per jitter run (500 = 10 s)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the runtime uses 1)")
    ap.add_argument("--quick", action="store_true", help="600 calls, 150 ticks")
    args = ap.parse_args()
    if args.quick:
        args.calls, args.ticks = 600, 150
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="woi_deploy_latency_") as tmp:
        tmp = Path(tmp)
        ckpt, source = _checkpoint(args.checkpoint, tmp)
        policy = load_policy(ckpt)
        onnx_path, _, meta_path = export_policy(ckpt, tmp / "export")
        meta = json.loads(meta_path.read_text())
        onnx = OnnxPolicy(onnx_path)
        spec = RuntimeSpec.from_policy(policy)
        result = {
            "benchmark": "deploy_latency",
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0],
                        "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
                        "loadavg_1m_at_start": os.getloadavg()[0]},
            "checkpoint": {"path": str(ckpt), "source": source, "preset": spec.preset, "method": spec.method},
            "inference_batch1": bench_inference(policy, onnx, meta, args.calls, rounds=10),
            "runtime_step": bench_step(spec, {"torch": TorchPolicy(policy), "onnx": onnx}, max(200, args.calls // 3)),
            "loop_50hz": bench_jitter(spec, onnx, args.ticks, policy.exp.env.scene),
        }
        result["machine"]["loadavg_1m_at_end"] = os.getloadavg()[0]
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
