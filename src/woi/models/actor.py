"""The WoI policy (Fig. 2) and the baselines' actors, as rsl_rl models (chosen by `class_name`).

WoIActor: action MLP on [normalised proprioception o_t, z^H = encoder(H_t), μ_pred, μ_est.detach()].
Switches remove inputs for the ablations: `use_mu_pred=False` (w/o VLM), `use_estimator=False`
(w/o estimator), both (w/o both); `history_encoder` picks cnn2d (paper) / cnn1d / lstm / none.

DWLActor: the DWL-style baseline — a denoising encoder over the proprioceptive history whose latent
must reconstruct the privileged state (decoder, MSE); the action MLP reads o_t and the latent.

Both subclass rsl_rl's MLPModel and keep its distribution, normalisation and PPO interface. Their
auxiliary losses (estimator MSE, reconstruction MSE) are trained by woi.rl.ppo.AuxiliaryPPO through
`auxiliary_loss` / `auxiliary_parameters`, never through the PPO loss.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, EmpiricalNormalization
from tensordict import TensorDict

from woi.models.encoders import make_encoder
from woi.models.estimator import FrictionEstimator

# Observation key under which AuxiliaryPPO puts an actor's detached features (μ_est, the DWL latent),
# computed once per update: they carry no PPO gradient and their modules do not change during the PPO
# epochs, so recomputing them for every minibatch only cost time (the estimator's LSTM was ~14 % of
# the update).
CACHED_FEATURES = "detached_features"


def _detached(obs: TensorDict, compute) -> torch.Tensor:
    """The features AuxiliaryPPO cached in `obs`, else `compute()` without gradient (= detached)."""
    if CACHED_FEATURES in obs.keys():
        return obs[CACHED_FEATURES]
    with torch.no_grad():
        return compute()


class WoIActor(MLPModel):
    """Groups: `policy` (B, D) is required; `history` (B, 3, J, L), `mu_pred` (B, 1) and `estimator`
    (B, L_est, D_est) are read when present in the actor's observation set and enabled."""

    # μ_est depends on the estimator's weights only (no normaliser), which AuxiliaryPPO changes after the
    # PPO epochs: the values computed while acting can stand in for a recomputation in the update.
    features_fixed_during_rollout = True

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 hidden_dims=(256, 128, 64), activation: str = "elu", obs_normalization: bool = True,
                 distribution_cfg: dict | None = None, history_encoder: str = "cnn2d", latent_dim: int = 32,
                 use_mu_pred: bool = True, use_estimator: bool = True, estimator_hidden: int = 64) -> None:
        # Plain attributes may be set before nn.Module.__init__; the modules are built in
        # _get_latent_dim, which MLPModel.__init__ calls before it builds the MLP.
        self._arch = dict(history_encoder=history_encoder, latent_dim=latent_dim, use_mu_pred=use_mu_pred,
                          use_estimator=use_estimator, estimator_hidden=estimator_hidden)
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg)

    # -------------------------------------------------------------- construction hooks of MLPModel
    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str):
        groups = list(obs_groups[obs_set])
        if "policy" not in groups:
            raise ValueError(f"WoIActor needs the 'policy' group in obs set {obs_set!r}, got {groups}")
        self._shapes = {g: tuple(obs[g].shape[1:]) for g in groups}
        return groups, self._shapes["policy"][0]

    def _get_latent_dim(self) -> int:
        a, shapes = self._arch, self._shapes
        kind = a["history_encoder"] if "history" in shapes else "none"
        c, j, length = shapes.get("history", (3, 1, 1))
        self.history_encoder, z_dim = make_encoder(kind, c, j, length, a["latent_dim"])
        self.use_history = z_dim > 0
        self.use_mu_pred = bool(a["use_mu_pred"]) and "mu_pred" in shapes
        self.use_estimator = bool(a["use_estimator"]) and "estimator" in shapes
        self.estimator = (FrictionEstimator(shapes["estimator"][-1], a["estimator_hidden"])
                          if self.use_estimator else None)
        return self.obs_dim + z_dim + int(self.use_mu_pred) + int(self.use_estimator)

    # -------------------------------------------------------------- forward
    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        parts = [self.obs_normalizer(obs["policy"])]
        if self.use_history:
            parts.append(self.history_encoder(obs["history"]))
        if self.use_mu_pred:
            parts.append(obs["mu_pred"])
        if self.use_estimator:
            parts.append(self.detached_features(obs))
        return torch.cat(parts, dim=-1)

    def detached_features(self, obs: TensorDict) -> torch.Tensor:
        """μ_est, detached: no action-loss gradient reaches the estimator."""
        return _detached(obs, lambda: self.estimator(obs["estimator"]))

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            self.obs_normalizer.update(obs["policy"])

    def estimate_friction(self, obs: TensorDict) -> torch.Tensor | None:
        return self.estimator(obs["estimator"]) if self.use_estimator else None

    # -------------------------------------------------------------- auxiliary learning
    def auxiliary_parameters(self) -> list[nn.Parameter]:
        return list(self.estimator.parameters()) if self.use_estimator else []

    def auxiliary_inputs(self) -> tuple[str, ...]:
        """The observation groups `auxiliary_loss` reads."""
        return ("estimator", "mu_contact") if self.use_estimator else ()

    def detached_inputs(self) -> tuple[str, ...]:
        """The groups only the detached features read (the PPO epochs skip them when those are cached)."""
        return ("estimator",) if self.use_estimator else ()

    def auxiliary_loss(self, obs: TensorDict) -> tuple[torch.Tensor, dict[str, float]] | None:
        if not self.use_estimator:
            return None
        loss = self.estimator.loss(obs["estimator"], obs["mu_contact"])
        return loss, {"estimator_mse": loss.item()}

    # -------------------------------------------------------------- export
    def input_groups(self) -> list[str]:
        groups = ["policy"]
        if self.use_history:
            groups.append("history")
        if self.use_mu_pred:
            groups.append("mu_pred")
        if self.use_estimator:
            groups.append("estimator")
        return groups

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return _ExportActor(self)

    def as_jit(self) -> nn.Module:
        return _ExportActor(self)


class DWLActor(MLPModel):
    """DWL-style baseline (Gu et al. 2024, simplified): noisy history → encoder → z; decoder(z) →
    privileged state (denoising reconstruction, MSE); action MLP on [o_t, z.detach()]."""

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 hidden_dims=(256, 128, 64), activation: str = "elu", obs_normalization: bool = True,
                 distribution_cfg: dict | None = None, latent_dim: int = 32,
                 encoder_dims=(256, 128), decoder_dims=(128, 128)) -> None:
        self._arch = dict(latent_dim=latent_dim, encoder_dims=encoder_dims, decoder_dims=decoder_dims)
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg)

    def _get_obs_dim(self, obs, obs_groups, obs_set):
        groups = list(obs_groups[obs_set])
        for g in ("policy", "history"):
            if g not in groups:
                raise ValueError(f"DWLActor needs the {g!r} group in obs set {obs_set!r}, got {groups}")
        self._shapes = {g: tuple(obs[g].shape[1:]) for g in groups}
        self._hist_dim = int(torch.tensor(obs["history"].shape[1:]).prod())
        self._priv_dim = obs["privileged"].shape[-1]
        return groups, obs["policy"].shape[-1]

    def _get_latent_dim(self) -> int:
        a = self._arch
        self.world_encoder = MLP(self._hist_dim, a["latent_dim"], a["encoder_dims"], "elu")
        self.world_decoder = MLP(a["latent_dim"], self._priv_dim, a["decoder_dims"], "elu")
        self.history_normalizer = EmpiricalNormalization(self._hist_dim)
        return self.obs_dim + a["latent_dim"]

    def encode(self, obs: TensorDict) -> torch.Tensor:
        return self.world_encoder(self.history_normalizer(obs["history"].flatten(1)))

    def get_latent(self, obs, masks=None, hidden_state=None):
        return torch.cat([self.obs_normalizer(obs["policy"]), self.detached_features(obs)], dim=-1)

    def detached_features(self, obs: TensorDict) -> torch.Tensor:
        """The world-model latent, detached: the reconstruction alone trains the encoder."""
        return _detached(obs, lambda: self.encode(obs))

    def update_normalization(self, obs):
        if self.obs_normalization:
            self.obs_normalizer.update(obs["policy"])
            self.history_normalizer.update(obs["history"].flatten(1))

    def estimate_friction(self, obs):
        return None

    def auxiliary_parameters(self):
        return list(self.world_encoder.parameters()) + list(self.world_decoder.parameters())

    def auxiliary_inputs(self):
        return ("history", "privileged")

    def detached_inputs(self):
        return ("history",)

    def auxiliary_loss(self, obs):
        loss = (self.world_decoder(self.encode(obs)) - obs["privileged"]).square().mean()
        return loss, {"reconstruction_mse": loss.item()}

    def input_groups(self):
        return ["policy", "history"]

    def as_onnx(self, verbose: bool = False):
        return _ExportActor(self)

    def as_jit(self):
        return _ExportActor(self)


def input_groups_of(actor: MLPModel) -> list[str]:
    """The observation groups an actor reads, in input order. WoI's and DWL's actors say which; rsl_rl's
    plain MLPModel (the LeggedGym-style baseline) reads all of its `obs_groups`."""
    return list(actor.input_groups()) if hasattr(actor, "input_groups") else list(actor.obs_groups)


def export_module(actor: MLPModel) -> nn.Module:
    """The deterministic actor on named group tensors, for any actor here. (rsl_rl's own `as_onnx` of a
    plain MLPModel takes one concatenated "obs" input, which the runtime does not build.)"""
    return actor.as_onnx() if hasattr(actor, "input_groups") else _ExportActor(actor)


class _ExportActor(nn.Module):
    """Deterministic actor on named input tensors, for ONNX / TorchScript export and deployment."""

    def __init__(self, actor: MLPModel):
        super().__init__()
        self.actor = copy.deepcopy(actor).cpu().eval()
        self.groups = input_groups_of(actor)
        self.deterministic = actor.distribution.as_deterministic_output_module()

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        obs = TensorDict(dict(zip(self.groups, inputs)), batch_size=[inputs[0].shape[0]])
        return self.deterministic(self.actor.mlp(self.actor.get_latent(obs)))

    def get_dummy_inputs(self):
        shapes = getattr(self.actor, "_shapes", None)
        if shapes is None and len(self.groups) == 1:    # a plain MLPModel: one flat group
            shapes = {self.groups[0]: (self.actor.obs_dim,)}
        if shapes is None:
            raise RuntimeError("actor has no recorded input shapes")
        return tuple(torch.zeros(1, *shapes[g]) for g in self.groups)

    @property
    def input_names(self):
        return list(self.groups)

    @property
    def output_names(self):
        return ["actions"]
