"""Widening a checkpoint to a preset with more joints (cpu → cpu_waist): what carries over exactly."""

from dataclasses import replace

import pytest
import torch
from rsl_rl.utils import resolve_callable
from tensordict import TensorDict

from woi.configs.presets import experiment
from woi.envs import observations as ob
from woi.rl.policy import experiment_from_checkpoint, load_policy
from woi.rl.trainer import Trainer
from woi.rl.widen import add_mu_pred, widen_checkpoint


def _random_state(joints: int, gen: torch.Generator, like: tuple | None = None):
    """A random one-env state and context; with `like`, its first joints (and everything else) copied."""
    s, c = ob.blank_state(joints)
    rand = lambda t: torch.randn(t.shape, generator=gen)  # noqa: E731
    s = replace(s, **{f: rand(getattr(s, f)) for f in ("base_ang_vel", "base_lin_vel", "joint_pos", "joint_vel",
                                                        "joint_torque", "joint_torque_demand", "foot_vel")})
    c = replace(c, commands=rand(c.commands), last_actions=rand(c.last_actions),
                gait_phase=torch.rand(1, generator=gen))
    if like is not None:
        s_old, c_old = like
        j = s_old.joint_pos.shape[1]
        for f in ("joint_pos", "joint_vel", "joint_torque", "joint_torque_demand"):
            getattr(s, f)[:, :j] = getattr(s_old, f)
        c.last_actions[:, :j] = c_old.last_actions
        s = replace(s, base_ang_vel=s_old.base_ang_vel, base_lin_vel=s_old.base_lin_vel, foot_vel=s_old.foot_vel)
        c = replace(c, commands=c_old.commands, gait_phase=c_old.gait_phase)
    return s, c


@pytest.mark.parametrize("terms", [ob.ACTOR_TERMS, ob.ESTIMATOR_TERMS, ob.PRIVILEGED_TERMS])
def test_column_map_finds_the_old_joints_in_the_wider_observation(terms):
    gen = torch.Generator().manual_seed(0)
    old = _random_state(12, gen)
    new = _random_state(13, gen, like=old)
    old_obs = torch.cat([t(*old) for t in terms], dim=-1)
    new_obs = torch.cat([t(*new) for t in terms], dim=-1)
    index = ob.column_map(terms, 12, 13)
    assert torch.equal(new_obs[:, index], old_obs)
    # The other columns hold the new joint: changing it changes some of them and nothing else.
    moved = _random_state(13, gen, like=old)
    moved_obs = torch.cat([t(*moved) for t in terms], dim=-1)
    changed = (moved_obs != new_obs).squeeze(0)
    assert not changed[index].any()
    assert changed.any() == (new_obs.shape[-1] > old_obs.shape[-1])


@pytest.fixture(scope="module")
def widened(tmp_path_factory):
    exp = experiment("cpu", "woi")
    exp.env.num_envs, exp.train.num_steps_per_env = 8, 4
    trainer = Trainer(exp, tmp_path_factory.mktemp("cpu"), quiet=True)
    trainer.learn(2)   # a trained state: moments in Adam, a curve, moved normaliser statistics
    old = trainer.state_dict()
    trainer.close()
    return old, widen_checkpoint(old, "cpu_waist")


def test_widened_checkpoint_keeps_the_counters_and_adds_the_waist(widened):
    old, new = widened
    assert (new["preset"], new["num_actions"], new["iteration"]) == ("cpu_waist", 13, old["iteration"])
    assert new["common_step_counter"] == old["common_step_counter"] and "history" not in new   # the curve: run dir
    exp = experiment_from_checkpoint(new)
    assert exp.env.scene.actuated_joints[-1] == "waist_yaw_joint"
    assert exp.env.num_envs == 8     # the old run's config, not the template's


def test_widened_policy_acts_as_the_old_one_on_the_old_inputs(widened, tmp_path):
    old_state, new_state = widened
    torch.save(old_state, tmp_path / "old.pt")
    torch.save(new_state, tmp_path / "new.pt")
    old, new = load_policy(tmp_path / "old.pt").actor, load_policy(tmp_path / "new.pt").actor
    gen = torch.Generator().manual_seed(1)
    shapes = new_state["obs_shapes"]
    obs_new = TensorDict({k: torch.randn(5, *v, generator=gen) for k, v in shapes.items()}, batch_size=[5])
    pol, est = ob.column_map(ob.ACTOR_TERMS, 12, 13), ob.column_map(ob.ESTIMATOR_TERMS, 12, 13)
    obs_old = TensorDict({"policy": obs_new["policy"][:, pol], "history": obs_new["history"][:, :, :12],
                          "mu_pred": obs_new["mu_pred"], "estimator": obs_new["estimator"][..., est]},
                         batch_size=[5])
    # The estimator sees only the old joints' columns of o_est.
    assert torch.allclose(new.estimate_friction(obs_new), old.estimate_friction(obs_old), atol=1e-6)
    # The action head: with the same z^H, the old joints' actions are the old policy's, the waist's is 0.
    latent_old = old.get_latent(obs_old)
    latent_new = new.get_latent(obs_new)
    grow = latent_new.shape[-1] - latent_old.shape[-1]
    latent_new[:, pol] = latent_old[:, :len(pol)]
    latent_new[:, len(pol) + grow:] = latent_old[:, len(pol):]
    actions_new, actions_old = new.mlp(latent_new), old.mlp(latent_old)
    assert torch.allclose(actions_new[:, :12], actions_old, atol=1e-5)
    assert torch.equal(actions_new[:, 12], torch.zeros(5))
    std = new_state["alg"]["actor_state_dict"]["distribution.std_param"]
    assert std[12] > 0 and torch.isclose(std[12], std[:12].mean())


def test_widened_critic_values_the_old_inputs_as_before(widened, tmp_path):
    def critic(state):
        cfg = dict(state["rsl_cfg"]["critic"])
        shapes = state["obs_shapes"]
        obs = TensorDict({k: torch.zeros(1, *v) for k, v in shapes.items()}, batch_size=[1])
        model = resolve_callable(cfg.pop("class_name"))(obs, state["rsl_cfg"]["obs_groups"], "critic", 1, **cfg)
        model.load_state_dict(state["alg"]["critic_state_dict"])
        return model.eval()

    old_state, new_state = widened
    gen = torch.Generator().manual_seed(2)
    x_new = torch.randn(5, new_state["obs_shapes"]["critic"][0], generator=gen)
    pol = ob.column_map(ob.ACTOR_TERMS, 12, 13)
    grow = x_new.shape[-1] - old_state["obs_shapes"]["critic"][0]
    x_old = torch.cat([x_new[:, pol], x_new[:, len(pol) + grow:]], dim=-1)
    v_new = critic(new_state)(TensorDict({"critic": x_new}, batch_size=[5]))
    v_old = critic(old_state)(TensorDict({"critic": x_old}, batch_size=[5]))
    assert torch.allclose(v_new, v_old, atol=1e-5)


def test_widened_run_resumes_and_trains(widened, tmp_path):
    _, new_state = widened
    exp = experiment_from_checkpoint(new_state)
    trainer = Trainer(exp, tmp_path / "waist", resume=True, quiet=True, checkpoint=new_state)
    rows = trainer.learn(1)
    assert trainer.iteration == new_state["iteration"] + 1 and torch.isfinite(torch.tensor(rows[-1]["loss/value"]))
    trainer.close()


def test_widening_refuses_a_preset_that_does_not_extend_the_old_joints(widened):
    _, new_state = widened
    with pytest.raises(ValueError, match="must actuate 'cpu_waist'"):
        widen_checkpoint(new_state, "cpu")


def test_woi_widen_writes_a_run_to_resume_and_refuses_to_overwrite_one(widened, tmp_path, capsys):
    from woi.cli import main

    old_state, _ = widened
    torch.save(old_state, tmp_path / "cpu.pt")
    run = tmp_path / "run"
    assert main(["widen", str(tmp_path / "cpu.pt"), "--preset", "cpu_waist", "--run-dir", str(run)]) == 0
    assert "woi train --preset cpu_waist --method woi" in capsys.readouterr().out
    written = torch.load(run / "checkpoints" / "latest.pt", weights_only=False)
    assert (written["preset"], written["num_actions"]) == ("cpu_waist", 13)
    with pytest.raises(SystemExit, match="already holds a run"):
        main(["widen", str(tmp_path / "cpu.pt"), "--preset", "cpu_waist", "--run-dir", str(run)])


# ---------------------------------------------------------------- the μ_pred input added (wo_vlm → woi)
@pytest.fixture(scope="module")
def with_mu_pred(tmp_path_factory):
    exp = experiment("cpu", "wo_vlm")
    exp.env.num_envs, exp.train.num_steps_per_env = 8, 4
    trainer = Trainer(exp, tmp_path_factory.mktemp("wo_vlm"), quiet=True)
    trainer.learn(2)
    old = trainer.state_dict()
    trainer.close()
    return old, add_mu_pred(old)


def test_added_mu_pred_makes_a_woi_run_that_reads_the_vlm(with_mu_pred):
    old, new = with_mu_pred
    assert (old["method"], new["method"], new["iteration"]) == ("wo_vlm", "woi", old["iteration"])
    exp = experiment_from_checkpoint(new)
    assert exp.env.oracle.enabled and exp.train.model.use_mu_pred and exp.env.num_envs == 8
    assert new["rsl_cfg"]["actor"]["use_mu_pred"] and "history" not in new
    assert [(e["method"], e["iteration"]) for e in new["lineage"]] == [("wo_vlm", old["iteration"])]


def test_added_mu_pred_acts_as_the_old_policy_whatever_mu_pred_reads(with_mu_pred, tmp_path):
    old_state, new_state = with_mu_pred
    torch.save(old_state, tmp_path / "old.pt")
    torch.save(new_state, tmp_path / "new.pt")
    old, new = load_policy(tmp_path / "old.pt"), load_policy(tmp_path / "new.pt")
    gen = torch.Generator().manual_seed(3)
    obs = TensorDict({k: torch.randn(6, *v, generator=gen) for k, v in new_state["obs_shapes"].items()},
                     batch_size=[6])
    before = old.act(obs)
    obs["mu_pred"] = torch.rand(6, 1, generator=gen)
    assert torch.allclose(new.act(obs), before, atol=1e-6)
    assert new.actor.use_mu_pred and not old.actor.use_mu_pred


def test_added_mu_pred_critic_ignores_mu_pred_at_first_and_trains(with_mu_pred, tmp_path):
    _, new_state = with_mu_pred
    mu_col = ob.actor_dim(12)
    critic = new_state["alg"]["critic_state_dict"]
    assert torch.equal(critic["mlp.0.weight"][:, mu_col], torch.zeros(critic["mlp.0.weight"].shape[0]))
    assert float(critic["obs_normalizer._std"][0, mu_col]) == 1.0   # not the constant input's zero spread
    trainer = Trainer(experiment_from_checkpoint(new_state), tmp_path / "woi", resume=True, quiet=True,
                      checkpoint=new_state)
    rows = trainer.learn(1)
    assert trainer.iteration == new_state["iteration"] + 1 and torch.isfinite(torch.tensor(rows[-1]["loss/value"]))
    assert trainer.state_dict()["lineage"] == new_state["lineage"]    # later checkpoints keep where it came from
    trainer.close()


def test_add_mu_pred_refuses_a_method_that_has_it(widened):
    old, _ = widened
    with pytest.raises(ValueError, match="method 'woi' has no"):
        add_mu_pred(old)


def test_woi_widen_add_mu_pred_writes_a_woi_run(with_mu_pred, tmp_path, capsys):
    from woi.cli import main

    old_state, _ = with_mu_pred
    torch.save(old_state, tmp_path / "wo_vlm.pt")
    assert main(["widen", str(tmp_path / "wo_vlm.pt"), "--add-mu-pred", "--run-dir", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "woi train --preset cpu --method woi" in out and "--schedule" not in out
    # at the iteration the shipped recipe continues from, the recipe's schedule is offered too
    torch.save({**old_state, "iteration": 5650}, tmp_path / "wo_vlm_5650.pt")
    assert main(["widen", str(tmp_path / "wo_vlm_5650.pt"), "--add-mu-pred", "--run-dir", str(tmp_path / "r3")]) == 0
    assert "--resume --schedule cpu_woi_from_wo_vlm" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="exactly one of"):
        main(["widen", str(tmp_path / "wo_vlm.pt"), "--run-dir", str(tmp_path / "r2")])
