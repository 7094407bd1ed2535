"""PPO training on rsl_rl, as a loop you can read top to bottom.

rsl_rl provides the algorithm (PPO, its storage, models and distribution); this loop replaces its
OnPolicyRunner for five things it lacks here: torch on one thread while MuJoCo's pool steps the
physics and on all cores for the update (woi.utils.threads), checkpoints written atomically with
the counters and RNG states needed to resume exactly, a tqdm bar with reward / episode length /
estimator MSE / steps-per-second, the run directory layout (config.json, git revision,
TensorBoard events, curve.jsonl, checkpoints/), and keeping the best checkpoint by a periodic walking evaluation
(`train.eval_interval`) rather than by reward. The evaluation is passed in (`Trainer(evaluate=...)`;
`woi train` passes woi.eval.selection's), so training does not depend on how policies are judged.

Distributed: run the same command under `torchrun --nproc_per_node=K`; each rank steps its own envs
(seed + rank), rsl_rl's PPO all-reduces the gradients (gloo on CPU, NCCL on GPU), and rank 0 alone
writes logs and checkpoints.
"""

from __future__ import annotations

import collections
import json
import math
import os
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
import torch.distributed as dist
from tqdm import tqdm

from woi.envs.locomotion import LocomotionEnv
from woi.rl.checkpoint import CHECKPOINT_VERSION, load_checkpoint, require_training_checkpoint, save_checkpoint
from woi.rl.curve import AUX_LOSSES, RESTART_KEY, append_curve, plot_curve, read_run_curve, reset_curve
from woi.rl.experiment import Experiment, experiment_dict
from woi.rl.ppo import AuxiliaryPPO
from woi.utils.threads import all_cores, torch_threads

if TYPE_CHECKING:
    from woi.rl.policy import LoadedPolicy


def git_revision() -> str:
    try:
        root = Path(__file__).resolve().parents[3]
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "") if rev.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@dataclass(frozen=True)
class EvalReport:
    """What a periodic evaluation says of a policy."""

    score: float                  # best.pt keeps the highest
    scalars: dict[str, float]     # logged as Eval/<name>
    summary: str = ""             # one line for the log


# The periodic evaluation (`train.eval_interval`): the current weights as a policy -> its report.
PeriodicEvaluation = Callable[["LoadedPolicy"], EvalReport]


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def distributed_setup(device: str) -> dict | None:
    """rsl_rl's multi-GPU config from torchrun's environment (None for a single process)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return None
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return {"global_rank": dist.get_rank(), "local_rank": int(os.environ.get("LOCAL_RANK", "0")),
            "world_size": world}


def sync_normalizers(modules, world_size: int) -> None:
    """Average the running observation statistics over ranks (rsl_rl all-reduces gradients but each
    rank's EmpiricalNormalization only sees its own envs, so without this the ranks' policies drift
    apart and rank 0's checkpoint holds rank 0's statistics only). Counts stay local: every rank has
    the same count, so the next local updates averaged again equal one update on all ranks' data."""
    from rsl_rl.modules import EmpiricalNormalization  # noqa: PLC0415
    for module in modules:
        for norm in module.modules():
            if not isinstance(norm, EmpiricalNormalization):
                continue
            mean = norm._mean.clone()
            dist.all_reduce(mean)
            mean /= world_size
            # pooled variance of equal-count groups: mean of (var_i + (mean_i - mean)^2)
            var = norm._var + (norm._mean - mean) ** 2
            dist.all_reduce(var)
            var /= world_size
            norm._mean.copy_(mean)
            norm._var.copy_(var)
            norm._std.copy_(var.sqrt())


def params_checksum(module: torch.nn.Module) -> float:
    """A float summary of every parameter and buffer (equal across ranks iff they are in sync)."""
    return float(sum((t.double() * (1 + i % 7)).sum() for i, t in enumerate(module.state_dict().values())
                     if t.is_floating_point()))


class Trainer:
    def __init__(self, exp: Experiment, run_dir: str | os.PathLike, resume: bool = False, quiet: bool = False,
                 device: str = "cpu", backend: str = "mujoco_cpu", checkpoint: dict | None = None,
                 reseed: bool = False, evaluate: PeriodicEvaluation | None = None):
        """`resume` continues from run_dir's latest.pt; pass its already-loaded `checkpoint` to skip
        reading it a second time. `reseed` resumes the weights and counters but draws from
        `exp.train.seed` instead of the checkpoint's random state: a branch, not a continuation.
        `evaluate` scores the policy every `train.eval_interval` iterations (needed when that is > 0)."""
        exp.train.validate()
        self.exp = exp
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.multi_gpu = distributed_setup(device)
        self.device = device
        self.rank = self.multi_gpu["global_rank"] if self.multi_gpu else 0
        self.is_main = self.rank == 0
        self.quiet = quiet or not self.is_main
        torch.manual_seed(exp.train.seed + self.rank)
        exp.env.seed = exp.train.seed + self.rank
        self.env = LocomotionEnv(exp.env, backend=backend)
        obs = self.env.get_observations()
        self.rsl_cfg = exp.train.rsl_rl_dict(list(obs.keys()))
        self.obs_shapes = {k: list(v.shape[1:]) for k, v in obs.items()}
        alg_cfg = json.loads(json.dumps(self.rsl_cfg))
        alg_cfg["multi_gpu"] = self.multi_gpu
        self.alg: AuxiliaryPPO = AuxiliaryPPO.construct_algorithm(obs, self.env, alg_cfg, device)
        self.iteration = 0
        self.env_steps = 0
        self.wall_seconds = 0.0
        self.history: list[dict] = []     # one row per iteration: the training curve
        self._curve_saved = 0             # rows of history already in the run dir's curve file
        self.best_score = -math.inf       # of the periodic walking evaluation (train.eval_interval)
        self.lineage: list[dict] = []     # conversions this run went through (woi widen), oldest first
        self.interrupted = False          # the last learn() ended on Ctrl-C / SIGTERM
        self._fresh_env = True            # every env at its episode's start: the next learn() spreads them
        self.evaluate = evaluate
        if resume:
            self._resume(checkpoint, restore_rng=not reseed)
        elif self.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self.ckpt_dir.mkdir(exist_ok=True)
            meta = {"experiment": experiment_dict(exp), "git": git_revision(), "obs_shapes": self.obs_shapes,
                    "backend": backend, "stepper": getattr(self.env.sim, "stepper", None),
                    "world_size": self.multi_gpu["world_size"] if self.multi_gpu else 1}
            (self.run_dir / "config.json").write_text(json.dumps(meta, indent=2, default=str))
        self.writer = None

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "version": CHECKPOINT_VERSION,
            "alg": self.alg.save(),
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "wall_seconds": self.wall_seconds,
            "common_step_counter": self.env.common_step_counter,
            "experiment": experiment_dict(self.exp),
            "preset": self.exp.preset,
            "method": self.exp.method,
            "obs_shapes": self.obs_shapes,
            "num_actions": self.env.num_actions,
            "rsl_cfg": self.rsl_cfg,
            "rng": {"torch": torch.get_rng_state(), "env": self.env.gen.get_state()},
            "best_score": self.best_score,
            "lineage": self.lineage,
        }

    def save(self, name: str | None = None) -> Path | None:
        if not self.is_main:
            return None
        path = self.ckpt_dir / (name or f"model_{self.iteration:05d}.pt")
        # The curve first: a kill between the two leaves rows past the checkpoint, which resume drops.
        append_curve(self.run_dir, self.history[self._curve_saved:])
        self._curve_saved = len(self.history)
        state = self.state_dict()
        save_checkpoint(state, path)
        save_checkpoint(state, self.ckpt_dir / "latest.pt")
        return path

    def _resume(self, state: dict | None = None, restore_rng: bool = True) -> None:
        if state is None:
            state = load_checkpoint(self.ckpt_dir / "latest.pt", expect_preset=self.exp.preset,
                                    expect_method=self.exp.method)
        require_training_checkpoint(state, self.ckpt_dir / "latest.pt", "resuming")
        self.alg.load(state["alg"], None, strict=True)
        if self.exp.train.ppo.schedule != "adaptive":
            # rsl_rl restores the saved rate with the optimiser; a fixed schedule means the configured
            # one (e.g. a lower rate set with --set to fine-tune a resumed run).
            self.alg.learning_rate = self.exp.train.ppo.learning_rate
            for group in self.alg.optimizer.param_groups:
                group["lr"] = self.alg.learning_rate
        self.iteration = state["iteration"]
        self.env_steps = state["env_steps"]
        self.wall_seconds = state["wall_seconds"]
        self._resume_curve(state)
        self.env.common_step_counter = state["common_step_counter"]
        self.best_score = state.get("best_score", -math.inf)
        self.lineage = list(state.get("lineage", []))
        if restore_rng:   # else keep the streams seeded from exp.train.seed above
            torch.set_rng_state(state["rng"]["torch"])
            self.env.gen.set_state(state["rng"]["env"])

    def _resume_curve(self, state: dict) -> None:
        """The curve up to the checkpoint's iteration: the run dir's curve file (or, from a checkpoint
        written while curves lived in checkpoints, its history), written back without later rows."""
        curve = read_run_curve(self.run_dir, upto=state["iteration"])
        if not curve and state.get("history"):
            curve = [r for r in state["history"] if r["iteration"] <= state["iteration"]]
        self.history = curve
        self._curve_saved = len(curve)
        if self.is_main:
            reset_curve(self.run_dir, curve)

    def evaluate_and_keep_best(self) -> float:
        """Score the current policy by the periodic evaluation (`evaluate`) and keep it as
        checkpoints/best.pt when it beats every earlier score; logs Eval/* scalars."""
        from woi.rl.policy import LoadedPolicy  # noqa: PLC0415
        policy = LoadedPolicy(self.alg.get_policy(), self.exp, {"iteration": self.iteration,
                                                                  "env_steps": self.env_steps})
        self.alg.eval_mode()       # forward only: nothing of the policy changes
        # Its own random draws too: the run trains the same with or without the periodic evaluation.
        cuda = [self.device] if torch.device(self.device).type == "cuda" else []   # "cuda": the current one
        try:
            with torch.inference_mode(), torch_threads(1), torch.random.fork_rng(devices=cuda):
                report = self.evaluate(policy)
        finally:
            self.alg.train_mode()
        score = report.score
        if self.writer is not None:
            self.writer.add_scalar("Eval/score", score, self.iteration)
            for name, value in report.scalars.items():
                self.writer.add_scalar(f"Eval/{name}", value, self.iteration)
        better = score > self.best_score
        if better:
            self.best_score = score
            save_checkpoint(self.state_dict(), self.ckpt_dir / "best.pt")
        tqdm.write(f"eval at {self.iteration}: score {score:.1f}" + (f" ({report.summary})" if report.summary else "")
                   + (" — new best, saved best.pt" if better else f" — best {self.best_score:.1f}"))
        return score

    # ------------------------------------------------------------------ the loop
    def learn(self, iterations: int, time_limit_s: float | None = None) -> list[dict]:
        """Run `iterations` PPO iterations (or until `time_limit_s` of wall time); checkpoint every
        save_interval and at the end."""
        from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415 — slow import
        tc, env, alg = self.exp.train, self.env, self.alg
        if tc.eval_interval and self.evaluate is None:
            raise ValueError(f"train.eval_interval={tc.eval_interval} needs a periodic evaluation: pass "
                             "Trainer(evaluate=...) (woi train passes woi.eval.selection's), or set it to 0")
        self.interrupted = False
        if self.writer is None and self.is_main:
            if tc.logger == "wandb":
                import wandb  # noqa: PLC0415 — optional
                wandb.init(project="woi", name=self.run_dir.name, config=experiment_dict(self.exp),
                           sync_tensorboard=True, resume="allow")
            self.writer = SummaryWriter(str(self.run_dir))
        update_threads = tc.update_threads or all_cores()
        alg.train_mode()
        if self.multi_gpu:
            alg.broadcast_parameters()
        restart = self._fresh_env
        if restart:
            # Spread the first episodes' ends over the episode length so resets don't come in waves: at a run's
            # start and at a resume alike, since a resumed run's envs all start over too.
            env.episode_length_buf = torch.randint_like(env.episode_length_buf, high=env.max_episode_length)
            self._fresh_env = False
        obs = env.get_observations()
        ep_reward = torch.zeros(env.num_envs)
        ep_length = torch.zeros(env.num_envs)
        finished_rewards: collections.deque = collections.deque(maxlen=200)
        finished_lengths: collections.deque = collections.deque(maxlen=200)
        start_it, end_it = self.iteration, self.iteration + iterations
        t_start = time.time()
        bar = tqdm(range(start_it, end_it), initial=0, total=iterations, disable=self.quiet,
                   desc=f"train {self.exp.preset}/{self.exp.method}", unit="it", dynamic_ncols=True)
        previous_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt) if self.is_main else None
        try:
            for it in bar:
                t0, c0 = time.time(), time.process_time()   # process_time: CPU of every thread, MuJoCo's pool too
                with torch.inference_mode(), torch_threads(1):
                    episode_logs: dict[str, list[float]] = collections.defaultdict(list)
                    for _ in range(tc.num_steps_per_env):
                        actions = alg.act(obs)
                        obs, rewards, dones, extras = env.step(actions)
                        alg.process_env_step(obs, rewards, dones, extras)
                        ep_reward += rewards
                        ep_length += 1
                        done_ids = dones.nonzero(as_tuple=False).flatten()
                        if len(done_ids):
                            finished_rewards.extend(ep_reward[done_ids].tolist())
                            finished_lengths.extend(ep_length[done_ids].tolist())
                            ep_reward[done_ids] = 0
                            ep_length[done_ids] = 0
                        for k, v in extras.get("log", {}).items():
                            episode_logs[k].append(float(v))
                    alg.compute_returns(obs)
                t1, c1 = time.time(), time.process_time()
                with torch_threads(update_threads):
                    losses = alg.update()
                if self.multi_gpu:
                    with torch.inference_mode():   # the statistics are inference tensors (updated while acting)
                        sync_normalizers([alg.actor, alg.critic], self.multi_gpu["world_size"])
                t2, c2 = time.time(), time.process_time()

                steps = tc.num_steps_per_env * env.num_envs
                self.iteration = it + 1
                self.env_steps += steps
                self.wall_seconds += t2 - t0
                row = {
                    "iteration": self.iteration, "env_steps": self.env_steps,
                    "wall_seconds": round(self.wall_seconds, 2),
                    "mean_reward": sum(finished_rewards) / max(len(finished_rewards), 1),
                    "mean_episode_length": sum(finished_lengths) / max(len(finished_lengths), 1),
                    "steps_per_s": steps / (t2 - t0), "collect_s": t1 - t0, "update_s": t2 - t1,
                    "collect_cpu_s": c1 - c0, "update_cpu_s": c2 - c1,
                    "learning_rate": alg.learning_rate,
                    "action_std": float(alg.get_policy().output_std.mean().detach()),
                    **{f"loss/{k}": v for k, v in losses.items()},
                    **{k: sum(v) / len(v) for k, v in episode_logs.items()},
                }
                if restart and it > 0:   # a resume: the curve marks it (the first episodes to end are short ones)
                    row[RESTART_KEY] = 1
                restart = False
                self.history.append(row)
                for k, v in row.items():
                    if k != "iteration" and self.writer is not None:
                        self.writer.add_scalar(k if "/" in k else f"Train/{k}", v, self.iteration)
                # A method without an estimator (w/o estimator, LeggedGym-style) shows "est=none", not a NaN loss.
                aux = {short: f"{losses[k]:.4f}" for k, short in AUX_LOSSES.items() if k in losses}
                bar.set_postfix(rew=f"{row['mean_reward']:.2f}", len=f"{row['mean_episode_length']:.0f}",
                                **(aux or {"est": "none"}), sps=f"{row['steps_per_s']:.0f}")
                if self.iteration % tc.save_interval == 0:
                    self.save()
                if tc.eval_interval and self.iteration % tc.eval_interval == 0 and self.is_main:
                    self.evaluate_and_keep_best()
                stop = time_limit_s is not None and time.time() - t_start > time_limit_s
                if self.multi_gpu:   # rank 0's clock decides, or a rank left behind waits forever in all_reduce
                    flag = torch.tensor([int(stop)], device=self.device)
                    dist.broadcast(flag, src=0)
                    stop = bool(flag.item())
                if stop:
                    break
        except KeyboardInterrupt:   # Ctrl-C / SIGTERM: keep what the finished iterations learned
            self.interrupted = True
            tqdm.write(f"interrupted at iteration {self.iteration}: saving a checkpoint")
        finally:
            if previous_sigterm is not None:
                signal.signal(signal.SIGTERM, previous_sigterm)

        self.save()
        if self.writer is not None:
            self.writer.flush()
        dump_dir = os.environ.get("WOI_RANK_DUMP_DIR")
        if dump_dir:   # test hook: every rank's view of the policy, to check that ranks stayed in sync
            Path(dump_dir).mkdir(parents=True, exist_ok=True)
            actor, critic = getattr(alg, "_raw_actor", alg.actor), getattr(alg, "_raw_critic", alg.critic)
            torch.save({"rank": self.rank, "iteration": self.iteration, "actor": actor.state_dict(),
                        "critic": critic.state_dict(), "actor_checksum": params_checksum(actor)},
                       Path(dump_dir) / f"rank{self.rank}.pt")
        if self.is_main and self.history:
            plot_curve(self.history, self.run_dir / "curve.png", title=f"{self.exp.preset}/{self.exp.method}")
        return self.history

    def close(self) -> None:
        """Close the env and the loggers, and leave the process group (a clean exit under torchrun)."""
        self.env.close()
        if self.writer is not None:
            self.writer.close()
            self.writer = None
            if self.exp.train.logger == "wandb":
                import wandb  # noqa: PLC0415 — optional
                wandb.finish()
        if self.multi_gpu and dist.is_initialized():
            dist.barrier()
            dist.destroy_process_group()
