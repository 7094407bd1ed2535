"""PPO (rsl_rl's) plus the auxiliary supervised losses of the actor: the friction estimator's MSE to
μ_contact (WoI) or the world-model reconstruction (DWL-style).

rsl_rl's PPO has no hook for an extra loss. Because the auxiliary modules are detached from the action
head, their parameters get no gradient from the PPO loss; training them with their own optimizer over
the same rollout is the same as adding their loss to PPO's (each parameter sees only its own loss).
That step comes *after* the PPO epochs: PPO's ratio, clipping and adaptive learning rate compare the
policy with the one that collected the rollout, and a world model or estimator moved first would move
that policy before PPO's first step (DWL's first-minibatch KL was 0.03-0.045, above 2 x desired_kl, so
its adaptive rate sat at the 1e-5 floor for its whole run; session 12).
"""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO

from woi.models.actor import CACHED_FEATURES


class AuxiliaryPPO(PPO):
    cache_detached_features = True   # False: recompute them per minibatch (same result, slower)

    def __init__(self, *args, aux_learning_rate: float = 1e-3, aux_epochs: int = 2,
                 aux_mini_batches: int = 4, **kwargs):
        super().__init__(*args, **kwargs)
        params = self.actor.auxiliary_parameters() if hasattr(self.actor, "auxiliary_parameters") else []
        self.aux_optimizer = torch.optim.Adam(params, lr=aux_learning_rate) if params else None
        self.aux_epochs = aux_epochs
        self.aux_mini_batches = aux_mini_batches
        self._acting_features: torch.Tensor | None = None   # (T, N, d), written by act

    def _reuses_acting_features(self) -> bool:
        """Whether the update can take the detached features the rollout computed while acting: they are
        the same numbers when the modules behind them do not change during the rollout (WoI's estimator;
        not DWL's encoder, whose history normaliser is updated at every step)."""
        return (self.cache_detached_features and self.aux_optimizer is not None
                and getattr(self.actor, "features_fixed_during_rollout", False))

    def act(self, obs):
        if not self._reuses_acting_features():
            return super().act(obs)
        features = self.actor.detached_features(obs)
        steps, envs = self.storage.observations.batch_size
        if self._acting_features is None or self._acting_features.shape[:2] != (steps, envs):
            self._acting_features = torch.zeros(steps, envs, features.shape[-1], device=features.device)
        self._acting_features[self.storage.step] = features
        acting = obs.copy()                     # a shallow copy: the env's obs stays as it is
        acting[CACHED_FEATURES] = features      # the actor reads them instead of running the estimator again
        actions = super().act(acting)
        self.transition.observations = obs      # the storage holds the observation groups only
        return actions

    def update_auxiliary(self) -> dict[str, float]:
        if self.aux_optimizer is None:
            return {}
        # Only the groups the auxiliary loss reads (with the pruning in `update`, 9 % off a WoI update).
        obs = self.storage.observations.select(*self.actor.auxiliary_inputs()).flatten(0, 1)   # (T·N, ...)
        total = obs.batch_size[0]
        size = max(1, total // self.aux_mini_batches)
        sums: dict[str, float] = {}
        count = 0
        for _ in range(self.aux_epochs):
            order = torch.randperm(total, device=obs.device)
            for start in range(0, total - size + 1, size):
                batch = obs[order[start:start + size]]
                loss, metrics = self.actor.auxiliary_loss(batch)
                self.aux_optimizer.zero_grad()
                loss.backward()
                if self.is_multi_gpu:   # average the auxiliary gradients over ranks, as PPO's
                    for p in self.actor.auxiliary_parameters():
                        if p.grad is not None:
                            torch.distributed.all_reduce(p.grad)
                            p.grad /= self.gpu_world_size
                torch.nn.utils.clip_grad_norm_(self.actor.auxiliary_parameters(), self.max_grad_norm)
                self.aux_optimizer.step()
                for k, v in metrics.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
        return {k: v / max(count, 1) for k, v in sums.items()}

    def update(self) -> dict[str, float]:
        storage_obs = self.storage.observations
        if self.cache_detached_features and self.aux_optimizer is not None:
            # The PPO epochs read the detached features from the cache, computed once for the rollout
            # instead of once per minibatch, so their inputs (the estimator's history, DWL's history)
            # and the auxiliary targets need not be gathered into every minibatch either.
            keys = ((set(self.actor.obs_groups) - set(self.actor.detached_inputs()))
                    | set(self.critic.obs_groups))
            obs = storage_obs.select(*sorted(keys))
            if self._reuses_acting_features():
                # A clone: acting ran in inference mode, and an inference tensor cannot be saved for backward.
                obs[CACHED_FEATURES] = self._acting_features.clone()
            else:
                with torch.no_grad():
                    features = self.actor.detached_features(storage_obs.flatten(0, 1))
                obs[CACHED_FEATURES] = features.reshape(*storage_obs.batch_size, -1)
            self.storage.observations = obs
        try:
            losses = super().update()
        finally:
            self.storage.observations = storage_obs   # the buffer the next rollout is written into
        # After PPO (see the module docstring); PPO's storage.clear() only rewinds the write cursor, so the
        # rollout is still there.
        losses.update(self.update_auxiliary())
        return losses

    def save(self) -> dict:
        saved = super().save()
        if self.aux_optimizer is not None:
            saved["aux_optimizer_state_dict"] = self.aux_optimizer.state_dict()
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        result = super().load(loaded_dict, load_cfg, strict)
        if self.aux_optimizer is not None and "aux_optimizer_state_dict" in loaded_dict:
            if load_cfg is None or load_cfg.get("optimizer"):
                self.aux_optimizer.load_state_dict(loaded_dict["aux_optimizer_state_dict"])
        return result
