"""Training configuration: the policy model and PPO. Defaults are what trained on this machine's CPU
(rsl_rl PPO, ELU 256-128-64, init std 0.8, 24 steps/env, lr 1e-3 adaptive, 5 epochs, 4 minibatches);
mjlab's G1 values agree on the PPO constants. The cpu presets
override the epochs (woi.configs.presets)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal, get_args

Actor = Literal["woi", "mlp", "dwl"]   # Fig. 2, LeggedGym-style, DWL-style
ACTORS = get_args(Actor)


@dataclass
class ModelConfig:
    actor: Actor = "woi"
    history_encoder: str = "cnn2d"      # cnn2d | cnn1d | lstm | none
    use_mu_pred: bool = True
    use_estimator: bool = True
    latent_dim: int = 32
    estimator_hidden: int = 32
    hidden_dims: tuple[int, ...] = (256, 128, 64)
    critic_hidden_dims: tuple[int, ...] = (256, 128, 64)
    activation: str = "elu"
    init_std: float = 0.8

    def validate(self) -> None:
        if self.actor not in ACTORS:
            raise ValueError(f"model.actor = {self.actor!r}: choose one of {ACTORS}")
        from woi.models.encoders import ENCODERS  # noqa: PLC0415
        if self.history_encoder not in ENCODERS:
            raise ValueError(f"model.history_encoder = {self.history_encoder!r}: choose one of {ENCODERS}")


@dataclass
class PPOConfig:
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.01
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    schedule: Literal["adaptive", "fixed"] = "adaptive"   # of the learning rate (rsl_rl): by KL, or fixed
    desired_kl: float = 0.01
    aux_learning_rate: float = 1e-3
    aux_epochs: int = 1
    aux_mini_batches: int = 4


@dataclass
class SymmetryConfig:
    """Left/right symmetry through rsl_rl's Symmetry (woi.rl.symmetry). Off by default: no shipped policy
    was trained with it."""
    augment: bool = False              # append every minibatch's mirror to the PPO loss (twice the update work)
    mirror_loss_coeff: float = 0.0     # > 0: weight of the MSE between the policy's mean on a mirrored state
                                       # and the mirrored mean

    @property
    def enabled(self) -> bool:
        return self.augment or self.mirror_loss_coeff > 0


@dataclass
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    symmetry: SymmetryConfig = field(default_factory=SymmetryConfig)
    num_steps_per_env: int = 24
    max_iterations: int = 3000
    save_interval: int = 50           # iterations between checkpoints
    # Iterations between short walking evaluations that keep checkpoints/best.pt (0: off), and
    # their episodes per scenario (woi.eval.selection; ~4 × 1000 steps of `eval_episodes` envs).
    eval_interval: int = 0
    eval_episodes: int = 16
    seed: int = 0
    # torch threads for the PPO update (0: all cores; MuJoCo's pool is idle then). On the 2-core
    # machine, unloaded: 0.69 s per update with 2 threads vs 0.99 s with 1. Use 1 when another
    # process shares the cores: there 2 threads made the update 2.5× slower.
    # Two runs side by side on 2 cores: give each one core, `--update-threads 1 --set env.nthread=1`
    # (WoI 3.7k + WoI_LSTM 2.3k env steps/s side by side; alone ≈ 5.0k and 3.1k. With MuJoCo's
    # 2-thread pool in each, the LSTM run fell to 0.9k: a pool's barrier waits for a thread that the
    # other process holds).
    update_threads: int = 0
    logger: Literal["tensorboard", "wandb"] = "tensorboard"

    def validate(self) -> None:
        self.model.validate()
        if self.num_steps_per_env < 1:
            raise ValueError(f"num_steps_per_env = {self.num_steps_per_env}: must be >= 1")
        if self.symmetry.mirror_loss_coeff < 0:
            raise ValueError(f"symmetry.mirror_loss_coeff = {self.symmetry.mirror_loss_coeff}: must be >= 0")
        if self.symmetry.enabled and self.model.actor == "dwl":
            raise ValueError("symmetry with model.actor = 'dwl': its world-model latent has no mirror")
        if self.eval_interval < 0 or self.eval_episodes < 1:
            raise ValueError(f"eval_interval = {self.eval_interval}, eval_episodes = {self.eval_episodes}: "
                             "need eval_interval >= 0 and eval_episodes >= 1")

    def _symmetry_cfg(self) -> dict | None:
        s = self.symmetry
        if not s.enabled:
            return None
        return {"data_augmentation_func": "woi.rl.symmetry:augment", "use_data_augmentation": s.augment,
                "use_mirror_loss": s.mirror_loss_coeff > 0, "mirror_loss_coeff": s.mirror_loss_coeff}

    def rsl_rl_dict(self, obs_keys) -> dict:
        """The dict rsl_rl's PPO.construct_algorithm expects."""
        m, p = self.model, self.ppo
        dist = {"class_name": "GaussianDistribution", "init_std": m.init_std}
        if m.actor == "woi":
            actor = {"class_name": "woi.models.actor:WoIActor", "history_encoder": m.history_encoder,
                     "latent_dim": m.latent_dim, "use_mu_pred": m.use_mu_pred, "use_estimator": m.use_estimator,
                     "estimator_hidden": m.estimator_hidden}
            actor_groups = [g for g in ("policy", "history", "mu_pred", "estimator") if g in obs_keys]
        elif m.actor == "dwl":
            actor = {"class_name": "woi.models.actor:DWLActor", "latent_dim": m.latent_dim}
            actor_groups = ["policy", "history"]
        else:
            actor = {"class_name": "rsl_rl.models:MLPModel"}
            actor_groups = ["policy"]
        actor.update(hidden_dims=list(m.hidden_dims), activation=m.activation, obs_normalization=True,
                     distribution_cfg=dist)
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "obs_groups": {"actor": actor_groups, "critic": ["critic"]},
            "actor": actor,
            "critic": {"class_name": "rsl_rl.models:MLPModel", "hidden_dims": list(m.critic_hidden_dims),
                       "activation": m.activation, "obs_normalization": True},
            "algorithm": {"class_name": "woi.rl.ppo:AuxiliaryPPO", **asdict(p), "rnd_cfg": None,
                          "symmetry_cfg": self._symmetry_cfg()},
            "multi_gpu": None,
        }
