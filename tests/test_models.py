"""The policy network: encoders, the estimator's detachment, ablation switches, export wrapper."""

import pytest
import torch
from tensordict import TensorDict

from woi.models.actor import DWLActor, WoIActor
from woi.models.encoders import ENCODERS, make_encoder

B, J, L, LE, DE = 8, 12, 10, 10, 68


def make_obs(batch=B):
    g = torch.Generator().manual_seed(0)
    return TensorDict({
        "policy": torch.randn(batch, 59, generator=g),
        "history": torch.randn(batch, 3, J, L, generator=g),
        "mu_pred": torch.rand(batch, 1, generator=g),
        "estimator": torch.randn(batch, LE, DE, generator=g),
        "mu_contact": torch.rand(batch, 1, generator=g),
        "privileged": torch.randn(batch, 18, generator=g),
        "critic": torch.randn(batch, 78, generator=g),
    }, batch_size=[batch])


GROUPS = {"actor": ["policy", "history", "mu_pred", "estimator"], "critic": ["critic"]}
DIST = {"class_name": "GaussianDistribution", "init_std": 0.8}


def actor(**kw):
    return WoIActor(make_obs(), GROUPS, "actor", J, distribution_cfg=dict(DIST), **kw)


@pytest.mark.parametrize("kind", ENCODERS)
def test_each_encoder_maps_histories_to_its_latent(kind):
    enc, dim = make_encoder(kind, 3, J, L, 24)
    h = torch.randn(B, 3, J, L)
    z = enc(h)
    assert z.shape == (B, dim)
    assert dim == (0 if kind == "none" else 24)
    if dim:
        # the latent depends on the history (not a constant)
        assert not torch.allclose(enc(h), enc(torch.randn(B, 3, J, L)))


def test_unknown_encoder_is_rejected():
    with pytest.raises(ValueError, match="unknown history encoder 'gru'"):
        make_encoder("gru", 3, J, L, 8)


def test_action_loss_does_not_reach_the_estimator():
    a = actor()
    obs = make_obs()
    a(obs).sum().backward()
    est_grads = [p.grad for p in a.estimator.parameters()]
    assert all(g is None or torch.count_nonzero(g) == 0 for g in est_grads)
    mlp_grads = [p.grad for p in a.mlp.parameters()]
    assert any(g is not None and torch.count_nonzero(g) > 0 for g in mlp_grads)


def test_estimator_loss_reaches_only_the_estimator():
    a = actor()
    loss, metrics = a.auxiliary_loss(make_obs())
    loss.backward()
    assert metrics["estimator_mse"] > 0
    assert all(p.grad is not None and torch.count_nonzero(p.grad) > 0 for p in a.estimator.parameters())
    others = [p for n, p in a.named_parameters() if not n.startswith("estimator.")]
    assert all(p.grad is None for p in others)


def test_actions_depend_on_estimator_output():
    a = actor()
    obs = make_obs()
    base = a(obs)
    with torch.no_grad():
        a.estimator.mlp[-1].bias += 5.0   # shifts μ_est only
    assert not torch.allclose(a(obs), base)


@pytest.mark.parametrize("flags,removed", [
    (dict(use_mu_pred=False), "mu_pred"),
    (dict(use_estimator=False), "estimator"),
    (dict(history_encoder="none"), "history"),
])
def test_ablation_switches_really_remove_their_input(flags, removed):
    full, cut = actor(), actor(**flags)
    assert cut.mlp[0].in_features < full.mlp[0].in_features
    assert removed not in cut.input_groups()
    obs = make_obs()
    out = cut(obs)
    changed = obs.clone()
    changed[removed] = changed[removed] + 3.0
    assert torch.allclose(cut(changed), out)          # that input no longer matters
    assert not torch.allclose(full(changed), full(obs))


def test_without_both_has_neither_friction_input():
    a = actor(use_mu_pred=False, use_estimator=False)
    assert a.input_groups() == ["policy", "history"]
    assert a.estimator is None and a.auxiliary_loss(make_obs()) is None


def test_dwl_reconstruction_trains_encoder_not_policy():
    obs = make_obs()
    a = DWLActor(obs, {"actor": ["policy", "history"], "critic": ["critic"]}, "actor", J, distribution_cfg=dict(DIST))
    loss, metrics = a.auxiliary_loss(obs)
    loss.backward()
    assert metrics["reconstruction_mse"] > 0
    assert all(p.grad is None for p in a.mlp.parameters())
    a.zero_grad()
    a(obs).sum().backward()
    assert all(p.grad is None or torch.count_nonzero(p.grad) == 0 for p in a.world_encoder.parameters())


def test_export_wrapper_matches_deterministic_actor():
    a = actor()
    obs = make_obs(3)
    wrapper = a.as_onnx()
    out = wrapper(*[obs[g] for g in wrapper.input_names])
    assert torch.allclose(out, a(obs), atol=1e-6)
    assert [t.shape[1:] for t in wrapper.get_dummy_inputs()] == [obs[g].shape[1:] for g in wrapper.input_names]
