"""`woi deploy sim2sim` (camera-in-the-loop MuJoCo) and `woi deploy real` (the G1 over DDS)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import traceback
from pathlib import Path

from woi.perception.base import CPU_IMAGE_BACKENDS, IMAGE_BACKENDS
from woi.utils.args import positive_float, positive_int, thread_count, video_size
from woi.utils.files import refuse_existing

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "cpu_woi.pt"


def _checkpoint(path: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise SystemExit(f"checkpoint not found: {p} (pass --checkpoint, a training .pt or an exported .onnx)")
    return p


def training_commands(path: Path):
    """The velocity-command ranges (CommandConfig) the policy at `path` was trained on: a training
    checkpoint's own, an exported .onnx's recorded ones (or its preset's). A file that is not a woi
    policy fails here, in one line, before anything is built."""
    if path.suffix == ".onnx":
        from google.protobuf.message import DecodeError  # noqa: PLC0415 — onnx's parser raises it

        from woi.configs.presets import experiment  # noqa: PLC0415
        from woi.rl.export import METADATA_FORMAT, onnx_metadata  # noqa: PLC0415
        try:
            meta = onnx_metadata(path)
        except DecodeError as err:
            raise ValueError(f"{path} is not a woi ONNX policy: {err}") from None
        if meta.get("format") != METADATA_FORMAT:
            raise ValueError(f"{path} is not a woi ONNX policy: no {METADATA_FORMAT} metadata "
                             "(write one with `woi export`)")
        commands = experiment(meta["preset"], meta["method"]).env.commands
        if "command_range" in meta:   # the policy's own ranges (exports record them), else its preset's
            vx, vy, wz = (tuple(r) for r in meta["command_range"])
            commands = dataclasses.replace(commands, lin_vel_x=vx, lin_vel_y=vy, ang_vel_z=wz)
        return commands
    from woi.rl.checkpoint import load_checkpoint  # noqa: PLC0415
    from woi.rl.policy import experiment_from_checkpoint  # noqa: PLC0415
    return experiment_from_checkpoint(load_checkpoint(path)).env.commands


def check_policy_and_command(path: Path, command) -> None:
    """Refuse a file that is not a woi policy, and a fixed command outside its training range."""
    training_commands(path).check_command(command, str(path))


def _fmt(v, digits: int = 1) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def summary_table(rows: list[dict]) -> str:
    """Markdown table of sim2sim summaries, one row per predictor."""
    head = ("| predictor | physics | scenario | N | E_succ % | E_surv % | E_stuck % | E_slip % | T_trial s "
            "| distance m | μ_pred MAE | predictor period (sim s) |")
    lines = [head, "|" + "|".join(["---"] * 12) + "|"]
    for r in rows:
        lines.append(f"| {r['predictor']} | {r['physics']} | {r['scenario']} | {r['n_episodes']} | "
                     f"{_fmt(r['E_succ'])} | {_fmt(r['E_surv'])} | {_fmt(r['E_stuck'])} | {_fmt(r['E_slip'])} | "
                     f"{_fmt(r['T_trial'], 2)} | {_fmt(r['mean_distance'], 2)} | {_fmt(r['mu_pred_mae'], 3)} | "
                     f"{_fmt(r['predictor_period_sim_s'], 2)} |")
    return "\n".join(lines)


def _sim2sim(args: argparse.Namespace) -> int:
    import torch  # noqa: PLC0415

    # sim2sim imports woi.sim.render (it picks the GL backend) before mujoco
    from woi.deploy.sim2sim import Sim2SimConfig, build_sim2sim  # noqa: PLC0415
    from woi.envs.governor import governor_from  # noqa: PLC0415

    checkpoint = _checkpoint(args.checkpoint)
    refuse_existing(*(p for p in (args.json, args.mp4) if p), force=args.force)
    check_policy_and_command(checkpoint, args.command)
    torch.set_num_threads(args.threads)   # batch-1 inference: more threads only add hand-over time
    cfg = Sim2SimConfig(scenario=args.scenario, episodes=args.episodes, physics=args.physics, seed=args.seed,
                        realtime=args.realtime, command=tuple(args.command),
                        governor=governor_from(args.speed_governor, args.governor_min_speed))
    rows, loops = [], {}
    for k, name in enumerate(args.predictor):
        sim = build_sim2sim(str(checkpoint), cfg, predictor=name, backend=args.backend,
                            predictor_checkpoint=args.predictor_checkpoint,
                            tracking_size=args.size if args.mp4 and k == 0 else None)
        try:
            if args.mp4 and k == 0:
                from woi.deploy.sim2sim import EpisodeVideo  # noqa: PLC0415

                video = EpisodeVideo(args.mp4, sim.spec.control_dt, fps=args.fps, egocentric=True)
                try:
                    sim.run_episode(0, on_tick=video)
                finally:
                    video.close()
                print(f"wrote {args.mp4} (episode 0 with the {name} predictor)")
            result = sim.run(progress=not args.quiet)
        finally:
            sim.close()
        rows.append(result.summary())
        loops[name] = result.loop
    print(summary_table(rows))
    print(cfg.thresholds.describe())
    if args.realtime:
        for name, rep in loops.items():
            j = rep.get("jitter", {})
            print(f"{name}: last episode {rep['ticks']} ticks, {rep['overruns']} late, {rep['skipped']} skipped, "
                  f"jitter p99 {1e3 * j.get('p99', math.nan):.2f} ms, step {rep['compute_ms_mean']:.2f} ms mean")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"config": {"checkpoint": str(checkpoint), "backend": args.backend,
                                                          **{k: v for k, v in vars(cfg).items() if k != "thresholds"}},
                                               "thresholds": cfg.thresholds.to_dict(), "results": rows,
                                               "loops": loops}, indent=2, default=_json_value))
        print(f"wrote {args.json}")
    return 0


def _json_value(value):
    """JSON for what json cannot write: a dataclass (the speed governor) as its fields, the rest as text."""
    return dataclasses.asdict(value) if dataclasses.is_dataclass(value) else str(value)


def _real(args: argparse.Namespace) -> int:
    import torch  # noqa: PLC0415

    from woi.deploy.real import RealConfig, run_real  # noqa: PLC0415
    from woi.deploy.runtime import load_runtime_policy  # noqa: PLC0415
    from woi.deploy.unitree_bridge import check_interface  # noqa: PLC0415
    from woi.envs.governor import governor_from  # noqa: PLC0415

    # Batch-1 inference: more threads only add hand-over time (2 threads on a busy 2-core machine: 375 ms a step).
    torch.set_num_threads(args.threads)
    checkpoint = _checkpoint(args.checkpoint)
    check_interface(args.interface)                      # one line at once, before the policy loads
    check_policy_and_command(checkpoint, args.command)
    spec, policy = load_runtime_policy(checkpoint, args.backend)
    cfg = RealConfig(interface=args.interface, domain_id=args.domain_id, lowcmd_topic=args.lowcmd_topic,
                     lowstate_topic=args.lowstate_topic, command_source=args.command_source,
                     command=tuple(args.command),
                     governor=governor_from(args.speed_governor, args.governor_min_speed), hold_s=args.hold,
                     max_seconds=args.max_seconds, fixed_mu=args.mu, ramp_s=args.ramp, zero_torque_s=args.zero_torque,
                     state_wait_s=args.state_wait, watchdog=not args.no_watchdog)
    predictor = None
    if args.mu is None:
        from woi.perception.base import make_predictor  # noqa: PLC0415

        kwargs = {"checkpoint": args.predictor_checkpoint} if args.predictor_checkpoint else {}
        predictor = make_predictor(args.predictor, **kwargs)
        if not args.camera:
            print("warning: no --camera: the predictor gets no frames and μ_pred falls back to the service's "
                  "safe value (assume ice)", file=sys.stderr)
    try:
        report = run_real(spec, policy, cfg, predictor=predictor, camera=args.camera)
    except ValueError:
        raise   # refused to start (no robot, a bad interface or state): one line, rc 2
    except BaseException:
        traceback.print_exc()   # the robot was left damping on the way out (run_real's close)
        _exit_now(1)
    p = report.policy
    print(f"start sequence: {report.start_ticks} ticks; safety: {report.safety_mode} {report.safety_reason}")
    if p is not None:
        print(f"policy: {p.ticks} ticks, {p.overruns} late, {p.skipped} skipped, step {p.compute_ms_mean:.2f} ms "
              f"mean / {p.compute_ms_p99:.2f} ms p99, μ_pred status {p.mu_status}")
    print(f"bridge: {report.bridge}")
    print(f"ended: {report.ended_by}; the robot was left damping (rc {report.exit_code})",
          file=sys.stderr if report.exit_code else sys.stdout)
    _exit_now(report.exit_code)


def _exit_now(code: int) -> None:
    """End `woi deploy real` at once: the robot is damping and the watchdog process dismissed, nothing
    is left to write, and the interpreter's teardown (torch, DDS) took 3–5 s on a busy machine."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


GOVERNOR_HELP = ("friction-aware speed governor (not the paper's method): cap the command's speed at "
                 "K × μ_pred m/s, e.g. 7 → 0.7 m/s on μ = 0.1 (default 0: off)")
GOVERNOR_MIN_HELP = "the governed speed never drops below V m/s (default 0)"


def register(sub) -> None:
    d = sub.add_parser("deploy", help="the on-robot runtime: sim2sim in MuJoCo or the real G1")
    dsub = d.add_subparsers(dest="deploy_command", metavar="TARGET")

    s = dsub.add_parser("sim2sim", help="camera-in-the-loop MuJoCo: policy + 1 Hz friction predictor")
    s.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT), help="training .pt or exported .onnx")
    s.add_argument("--predictor", nargs="+", choices=(*CPU_IMAGE_BACKENDS, "oracle"), default=["cnn", "oracle"],
                   help="one or more predictors, compared side by side (default: cnn oracle)")
    s.add_argument("--predictor-checkpoint", default=None,
                   help="image predictor folder (default: each backend's shipped one)")
    s.add_argument("--episodes", type=positive_int, default=20)
    s.add_argument("--scenario", default="1.0->0.1",
                   help="a woi eval scenario (mu=0.3, 1.0->0.1, 0.8->0.2@1.5) or a real-world scene: "
                        "tile_floor, ice_patch, snow_patch")
    s.add_argument("--physics", choices=("full", "policy"), default="full",
                   help="full: full collision, dt 0.005×4 (default); policy: the policy's training physics")
    s.add_argument("--backend", choices=("torch", "onnx"), default="torch")
    s.add_argument("--command", type=float, nargs=3, default=[1.0, 0.0, 0.0], metavar=("VX", "VY", "WZ"))
    s.add_argument("--speed-governor", type=float, default=0.0, metavar="K", help=GOVERNOR_HELP)
    s.add_argument("--governor-min-speed", type=float, default=0.0, metavar="V", help=GOVERNOR_MIN_HELP)
    s.add_argument("--realtime", action="store_true", help="hold 50 Hz on the wall clock, predictor in its thread")
    s.add_argument("--mp4", default=None, help="also render episode 0 of the first predictor to this file")
    s.add_argument("--fps", type=positive_float, default=25.0)
    s.add_argument("--size", type=video_size, default=(360, 480), help="video WIDTHxHEIGHT (default 480x360)")
    s.add_argument("--json", default=None, help="write the results here")
    s.add_argument("--force", action="store_true", help="replace an existing --json / --mp4 (default: refuse)")
    s.add_argument("--threads", type=thread_count, default=1, help="torch threads (default 1)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_sim2sim)

    r = dsub.add_parser("real", help="the policy on a real G1 over unitree_sdk2py DDS, behind the safety layer")
    r.add_argument("--interface", required=True, help="network interface wired to the robot (e.g. enp3s0)")
    r.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT), help="training .pt or exported .onnx")
    r.add_argument("--backend", choices=("torch", "onnx"), default="onnx")
    r.add_argument("--domain-id", type=int, default=0)
    r.add_argument("--lowcmd-topic", default="rt/lowcmd", help="DDS topic of the commands (default rt/lowcmd)")
    r.add_argument("--lowstate-topic", default="rt/lowstate", help="DDS topic of the states (default rt/lowstate)")
    r.add_argument("--command-source", choices=("gamepad", "fixed"), default="gamepad")
    r.add_argument("--command", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("VX", "VY", "WZ"),
                   help="the fixed command (command-source fixed)")
    r.add_argument("--speed-governor", type=float, default=0.0, metavar="K", help=GOVERNOR_HELP)
    r.add_argument("--governor-min-speed", type=float, default=0.0, metavar="V", help=GOVERNOR_MIN_HELP)
    r.add_argument("--camera", default=None, help="camera device or video file for the predictor, e.g. /dev/video4")
    r.add_argument("--predictor", choices=IMAGE_BACKENDS, default="cnn")
    r.add_argument("--predictor-checkpoint", default=None)
    r.add_argument("--mu", type=float, default=None, help="fixed μ_pred instead of a predictor (gantry tests)")
    r.add_argument("--zero-torque", type=float, default=1.0, help="s limp before the ramp")
    r.add_argument("--ramp", type=float, default=2.0, help="s ramp to the default pose")
    r.add_argument("--hold", type=float, default=None, help="s to hold the pose (default: until `start`)")
    r.add_argument("--max-seconds", type=float, default=None, help="stop the policy after this long")
    r.add_argument("--state-wait", type=positive_float, default=5.0, help="s to wait for the robot's first state")
    r.add_argument("--threads", type=thread_count, default=1, help="torch threads (default 1)")
    r.add_argument("--no-watchdog", action="store_true",
                   help="no watchdog process (it damps the robot if woi itself dies, e.g. SIGKILL)")
    r.set_defaults(func=_real)

    d.set_defaults(func=lambda args: (d.print_help(), 2)[1])
