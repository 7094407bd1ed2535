"""`woi play`: run a policy checkpoint through one episode of a scenario in the camera-in-the-loop
simulation (woi.deploy.sim2sim) — in MuJoCo's viewer when a display exists, else rendered to an
MP4 (or GIF) from a camera tracking the pelvis, optionally side by side with the head camera the
friction predictor sees. Every frame carries an overlay of μ_contact (under the feet), μ_pred (the
predictor, 1 Hz) and μ_est (the policy's estimator).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "cpu_woi.pt"


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _font(size: int):
    from PIL import ImageFont  # noqa: PLC0415

    try:
        return ImageFont.load_default(size=size)
    except TypeError:          # Pillow < 10.1 has no sized default font
        return ImageFont.load_default()


def overlay(frame: np.ndarray, lines: list[str]) -> np.ndarray:
    """Text lines on a dark band in the top-left corner of an RGB frame."""
    from PIL import Image, ImageDraw  # noqa: PLC0415

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img, "RGBA")
    size = max(10, frame.shape[0] // 24)
    font = _font(size)
    width = max(draw.textlength(t, font=font) for t in lines) + 12
    draw.rectangle([0, 0, width, len(lines) * (size + 4) + 8], fill=(0, 0, 0, 150))
    for k, text in enumerate(lines):
        draw.text((6, 4 + k * (size + 4)), text, fill=(255, 255, 255, 255), font=font)
    return np.asarray(img)


def side_by_side(main: np.ndarray, head: np.ndarray) -> np.ndarray:
    """The head-camera image scaled (nearest) to the main frame's height, to its right."""
    h = main.shape[0]
    k = max(1, h // head.shape[0])
    big = np.repeat(np.repeat(head, k, axis=0), k, axis=1)
    pad = np.zeros((h, big.shape[1], 3), dtype=np.uint8)
    top = (h - big.shape[0]) // 2
    pad[top:top + big.shape[0]] = big[:h]
    return np.concatenate([main, pad], axis=1)


class EpisodeVideo:
    """An `on_tick` hook for Sim2Sim.run_episode that writes every k-th control step as a frame."""

    def __init__(self, path: str | Path, control_dt: float, fps: float = 25.0, egocentric: bool = False,
                 max_frames: int | None = None):
        import imageio.v2 as imageio  # noqa: PLC0415

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.every = max(1, int(round(1.0 / (fps * control_dt))))
        self.fps = 1.0 / (self.every * control_dt)
        self.egocentric = egocentric
        self.max_frames = max_frames
        self.frames = 0
        self._tick = 0
        if self.path.suffix.lower() == ".gif":
            self.writer = imageio.get_writer(self.path, mode="I", duration=1.0 / self.fps, loop=0)
        else:
            self.writer = imageio.get_writer(self.path, fps=self.fps, codec="libx264", quality=7,
                                             macro_block_size=8, ffmpeg_log_level="error")

    def __call__(self, out, sim, trace) -> None:
        k = self._tick
        self._tick += 1
        if k % self.every or (self.max_frames is not None and self.frames >= self.max_frames):
            return
        robot = sim.robot
        frame = robot.render_tracking()
        mu_est = "n/a" if out.mu_est is None else f"{out.mu_est:.2f}"
        lines = [f"t {trace.time[-1]:5.2f} s   x {trace.base_x[-1]:5.2f} m",
                 f"mu_contact {trace.mu_contact[-1]:.2f}",
                 f"mu_pred    {out.mu_pred:.2f}  ({sim.predictor_name}, {trace.mu_status[-1]})",
                 f"mu_est     {mu_est}"]
        frame = overlay(frame, lines)
        if self.egocentric:
            frame = side_by_side(frame, robot.render_head())
        self.writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        self.writer.close()


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like 480x360, got {text!r}") from None
    if w < 16 or h < 16 or w % 8 or h % 8:
        raise argparse.ArgumentTypeError(f"--size {text!r}: width and height must be >= 16 and multiples of 8")
    return h, w


def play(args: argparse.Namespace) -> int:
    # sim2sim imports woi.sim.render (it picks the GL backend) before mujoco
    from woi.deploy.sim2sim import Sim2SimConfig, build_sim2sim  # noqa: PLC0415

    checkpoint = Path(args.checkpoint)
    if not checkpoint.exists():
        print(f"checkpoint not found: {checkpoint}", file=sys.stderr)
        return 2
    viewer = args.mp4 is None and has_display() and not args.no_viewer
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
            out = Path(args.mp4 or "play.mp4")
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


def register(sub) -> None:
    p = sub.add_parser("play", help="run a checkpoint in the viewer or render an MP4 of an episode")
    p.add_argument("checkpoint", nargs="?", default=str(DEFAULT_CHECKPOINT),
                   help=f"training checkpoint (.pt) or exported .onnx (default {DEFAULT_CHECKPOINT.name})")
    p.add_argument("--scenario", default="1.0->0.1", help="e.g. mu=0.3, 1.0->0.1 (default)")
    p.add_argument("--mp4", default=None, help="write the episode to this .mp4 (or .gif) instead of the viewer")
    p.add_argument("--egocentric", action="store_true", help="the head camera beside the tracking view")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--predictor", choices=("cnn", "oracle"), default="cnn")
    p.add_argument("--physics", choices=("policy", "full"), default="policy",
                   help="the policy's own physics (default) or the full-fidelity sim2sim model")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch")
    p.add_argument("--command", type=float, nargs=3, default=[1.0, 0.0, 0.0], metavar=("VX", "VY", "WZ"))
    p.add_argument("--fps", type=float, default=25.0)
    p.add_argument("--size", type=_size, default=(360, 480), help="tracking view WIDTHxHEIGHT (default 480x360)")
    p.add_argument("--max-frames", type=int, default=None, help="stop writing frames after this many")
    p.add_argument("--no-viewer", action="store_true", help="render a file even when a display exists")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=play)


__all__ = ["register", "play", "EpisodeVideo", "overlay", "side_by_side"]
