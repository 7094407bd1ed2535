"""`woi play`: run a policy checkpoint through one episode of a scenario in the camera-in-the-loop
simulation (woi.deploy.sim2sim) — in MuJoCo's viewer when a display exists, else rendered to an
MP4 (or GIF) from a camera tracking the pelvis, optionally side by side with the head camera the
friction predictor sees. Every frame carries an overlay of μ_contact (under the feet), μ_pred (the
predictor, 1 Hz) and μ_est (the policy's estimator).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from woi.deploy.cli import check_policy_and_command
from woi.perception.base import CPU_IMAGE_BACKENDS
from woi.utils.args import positive_float, positive_int
from woi.utils.args import video_size as _size
from woi.utils.files import refuse_existing

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "cpu_woi.pt"


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def play(args: argparse.Namespace) -> int:
    # sim2sim imports woi.sim.render (it picks the GL backend) before mujoco
    from woi.deploy.sim2sim import EpisodeVideo, Sim2SimConfig, build_sim2sim  # noqa: PLC0415

    checkpoint = Path(args.checkpoint)
    if not checkpoint.exists():
        print(f"woi play: error: checkpoint not found: {checkpoint}", file=sys.stderr)
        return 2
    viewer = args.mp4 is None and has_display() and not args.no_viewer
    out = None if viewer else Path(args.mp4 or default_video_path(checkpoint, args.scenario))
    if out is not None:
        refuse_existing(out, force=args.force)
    check_policy_and_command(checkpoint, args.command)
    cfg = Sim2SimConfig(scenario=args.scenario, episodes=1, physics=args.physics, seed=args.seed,
                        realtime=viewer, command=tuple(args.command))
    sim = build_sim2sim(str(checkpoint), cfg, predictor=args.predictor, backend=args.backend,
                        tracking_size=None if viewer else args.size)
    steps = max(1, int(round(args.seconds / sim.spec.control_dt)))
    try:
        if viewer:
            import mujoco.viewer  # noqa: PLC0415

            with mujoco.viewer.launch_passive(sim.robot.model, sim.robot.data) as view:
                metrics, trace, _, _ = sim.run_episode(0, steps=steps, on_tick=lambda *a: view.sync())
        else:
            video = EpisodeVideo(out, sim.spec.control_dt, args.fps, args.egocentric, args.max_frames)
            try:
                metrics, trace, _, _ = sim.run_episode(0, steps=steps, on_tick=video)
            finally:
                video.close()
            print(f"wrote {out} ({video.frames} frames at {video.fps:g} fps)")
    finally:
        sim.close()
    result = metrics.summarize(sim.scenario.name)
    fell = "fell" if result.E_fall else "did not fall"
    print(f"{sim.scenario.name}: {len(trace.time) * sim.spec.control_dt:.1f} s, {fell}, "
          f"distance {result.mean_distance:.2f} m, slip {result.E_slip:.1f} %, "
          f"predictor calls {len(trace.predictions)}")
    return 0


def default_video_path(checkpoint: Path, scenario: str) -> Path:
    """Where `woi play` writes its video without --mp4: under runs/, named by checkpoint and scenario."""
    name = re.sub(r"[^A-Za-z0-9._=-]+", "_", scenario.replace("->", "_to_"))
    return Path("runs") / "play" / f"{checkpoint.stem}_{name}.mp4"


def register(sub) -> None:
    p = sub.add_parser("play", help="run a checkpoint in the viewer or render an MP4 of an episode")
    p.add_argument("checkpoint", nargs="?", default=str(DEFAULT_CHECKPOINT),
                   help=f"training checkpoint (.pt) or exported .onnx (default {DEFAULT_CHECKPOINT.name})")
    p.add_argument("--scenario", default="1.0->0.1", help="e.g. mu=0.3, 1.0->0.1 (default)")
    p.add_argument("--mp4", default=None, help="write the episode to this .mp4 (or .gif) instead of the viewer "
                                               "(without a display: runs/play/<checkpoint>_<scenario>.mp4)")
    p.add_argument("--force", action="store_true", help="replace an existing video (default: refuse)")
    p.add_argument("--egocentric", action="store_true", help="the head camera beside the tracking view")
    p.add_argument("--seconds", type=positive_float, default=20.0)
    p.add_argument("--predictor", choices=(*CPU_IMAGE_BACKENDS, "oracle"), default="cnn")
    p.add_argument("--physics", choices=("policy", "full"), default="policy",
                   help="the policy's own physics (default) or the full-fidelity sim2sim model")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch")
    p.add_argument("--command", type=float, nargs=3, default=[1.0, 0.0, 0.0], metavar=("VX", "VY", "WZ"))
    p.add_argument("--fps", type=positive_float, default=25.0)
    p.add_argument("--size", type=_size, default=(360, 480), help="tracking view WIDTHxHEIGHT (default 480x360)")
    p.add_argument("--max-frames", type=positive_int, default=None, help="stop writing frames after this many")
    p.add_argument("--no-viewer", action="store_true", help="render a file even when a display exists")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=play)


__all__ = ["register", "play"]
