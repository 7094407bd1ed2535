"""Training: repeatable seeds, resume after a kill, the paper preset's smoke run, the throughput benchmark."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from woi.configs.presets import experiment
from woi.rl.checkpoint import load_checkpoint
from woi.rl.curve import load_history
from woi.rl.trainer import Trainer


def tiny(preset="cpu", method="woi", seed=0):
    exp = experiment(preset, method)
    exp.env.num_envs = 8
    exp.train.num_steps_per_env = 4
    exp.train.save_interval = 1
    exp.train.seed = seed
    return exp


def test_same_seed_same_run(tmp_path):
    a = Trainer(tiny(), tmp_path / "a", quiet=True).learn(2)
    b = Trainer(tiny(), tmp_path / "b", quiet=True).learn(2)
    keys = ("mean_reward", "loss/surrogate", "loss/value", "loss/estimator_mse")
    assert [[r[k] for k in keys] for r in a] == [[r[k] for k in keys] for r in b]
    c = Trainer(tiny(seed=1), tmp_path / "c", quiet=True).learn(2)
    assert [r["loss/value"] for r in c] != [r["loss/value"] for r in a]
    # each phase's CPU time (all threads) is kept beside its wall time: benchmarks/train_throughput.py reads both
    assert all(r["collect_cpu_s"] > 0 and r["update_cpu_s"] > 0 for r in a)


def test_throughput_benchmark_measures_the_reference_method_in_the_same_run():
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "train_throughput.py"
    proc = subprocess.run([sys.executable, str(script), "--num-envs", "8", "--iterations", "1",
                           "--reference-method", "legged_gym", "--set", "train.num_steps_per_env=4"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    assert result["method"] == "woi" and result["steps_per_iteration"] == 32
    assert result["reference"]["method"] == "legged_gym" and result["reference"]["preset"] == "cpu"
    assert result["ratio"] > 0 and result["reference"]["ratio"] > 0
    assert result["train_rate_vs_reference"] == pytest.approx(
        result["train_env_steps_per_s"] / result["reference"]["train_env_steps_per_s"], abs=2e-3)


def test_throughput_benchmark_measures_a_reference_preset_with_the_same_method():
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "train_throughput.py"
    proc = subprocess.run([sys.executable, str(script), "--preset", "cpu_waist", "--num-envs", "8", "--iterations", "1",
                           "--reference-preset", "cpu", "--set", "train.num_steps_per_env=4"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    assert (result["preset"], result["method"]) == ("cpu_waist", "woi")
    assert (result["reference"]["preset"], result["reference"]["method"]) == ("cpu", "woi")
    assert result["reference"]["train_env_steps_per_s"] > 0


def test_checkpoint_rejects_another_preset(tmp_path):
    Trainer(tiny(), tmp_path / "r", quiet=True).learn(1)
    with pytest.raises(ValueError, match="preset 'cpu'.*'paper'"):
        load_checkpoint(tmp_path / "r" / "checkpoints" / "latest.pt", expect_preset="paper")


def test_resume_after_kill_continues_from_last_checkpoint(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "woi.cli", "train", "--num-envs", "8", "--steps-per-env", "4",
           "--save-interval", "1", "--iterations", "1000", "--run-dir", str(run)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    latest = run / "checkpoints" / "latest.pt"
    deadline = time.time() + 240
    try:
        while time.time() < deadline:
            if latest.exists() and load_checkpoint(latest)["iteration"] >= 2:
                break
            time.sleep(0.5)
        else:
            pytest.fail("training wrote no second checkpoint in time")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = load_checkpoint(latest)          # atomic writes: the file is complete even after a kill
    assert before["iteration"] >= 2
    resumed = Trainer(tiny(), run, resume=True, quiet=True)
    assert resumed.iteration == before["iteration"]
    assert resumed.env_steps == before["env_steps"] == before["iteration"] * 8 * 4
    assert resumed.env.common_step_counter == before["common_step_counter"]
    resumed.learn(1)
    after = load_checkpoint(latest)
    assert after["iteration"] == before["iteration"] + 1
    assert after["env_steps"] == before["env_steps"] + 32
    assert [r["iteration"] for r in load_history(run)] == list(range(1, before["iteration"] + 2))   # no row twice
    actor_before = before["alg"]["actor_state_dict"]
    assert any(not torch.equal(v, after["alg"]["actor_state_dict"][k]) for k, v in actor_before.items())


def test_paper_preset_starts_and_makes_progress(tmp_path):
    exp = tiny("paper")
    trainer = Trainer(exp, tmp_path / "paper", quiet=True)
    assert trainer.env.num_actions == 29
    history = trainer.learn(2)
    assert trainer.env_steps == 2 * 8 * 4
    assert all(torch.isfinite(torch.tensor(r["loss/value"])) for r in history)
    assert (tmp_path / "paper" / "checkpoints" / "latest.pt").exists()


@pytest.mark.parametrize("method", ["legged_gym", "dwl", "wo_both", "woi_lstm"])
def test_each_method_trains_an_iteration(tmp_path, method):
    trainer = Trainer(tiny(method=method), tmp_path / method, quiet=True)
    history = trainer.learn(1)
    assert history[-1]["env_steps"] == 32


def test_sigterm_saves_the_finished_iterations(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "woi.cli", "train", "--num-envs", "8", "--steps-per-env", "4",
           "--save-interval", "1000", "--iterations", "100000", "--run-dir", str(run)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    chunks: list[bytes] = []
    reader = threading.Thread(target=lambda: chunks.extend(iter(lambda: os.read(proc.stdout.fileno(), 4096), b"")),
                              daemon=True)
    reader.start()
    # Signal once the progress bar shows two finished iterations (no periodic checkpoint is due), however
    # slow the machine: a fixed wait signalled before the first one on a loaded runner.
    deadline = time.time() + 300
    while time.time() < deadline and not re.search(rb"\b([2-9]|\d{2,})/100000", b"".join(chunks)):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=120)
    reader.join(timeout=10)
    out = b"".join(chunks).decode(errors="replace")
    assert proc.returncode == 0, out
    assert "interrupted" in out
    state = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert state["iteration"] >= 1 and state["env_steps"] == state["iteration"] * 32


def test_periodic_walking_evaluation_keeps_the_best_checkpoint(tmp_path, monkeypatch):
    from woi.eval.config import EvalConfig, EvalThresholds
    from woi.eval.selection import PeriodicSelection, SelectionConfig
    # Short episodes keep the test fast; the scoring is woi.eval.selection's own.
    monkeypatch.setattr(SelectionConfig, "eval_config", lambda self: EvalConfig(
        episodes=self.episodes, scenarios=("mu=1.0", "1.0->0.1"), seed=self.seed,
        thresholds=EvalThresholds(episode_steps=60)))
    exp = tiny()
    exp.train.eval_interval, exp.train.eval_episodes = 1, 1
    with pytest.raises(ValueError, match="train.eval_interval=1 needs a periodic evaluation"):
        Trainer(exp, tmp_path / "none", quiet=True).learn(1)   # never silently skipped
    trainer = Trainer(exp, tmp_path / "r", quiet=True, evaluate=PeriodicSelection.of(exp))
    scores = []
    original = trainer.evaluate_and_keep_best
    trainer.evaluate_and_keep_best = lambda: scores.append(original()) or scores[-1]
    trainer.learn(2)
    assert len(scores) == 2 and all(0.0 <= s <= 100.0 for s in scores)
    best = load_checkpoint(tmp_path / "r" / "checkpoints" / "best.pt")
    assert best["best_score"] == max(scores)
    assert best["iteration"] == 1 + scores.index(max(scores))   # the first of equal scores is kept
    resumed = Trainer(exp, tmp_path / "r", resume=True, quiet=True)
    assert resumed.best_score == max(scores)
    exp.train.eval_interval = 0                        # the evaluation leaves the training's random draws alone
    plain = Trainer(exp, tmp_path / "plain", quiet=True)
    plain.learn(2)
    for a, b in zip(plain.alg.get_policy().parameters(), trainer.alg.get_policy().parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("method", ["woi", "dwl"])
def test_cached_detached_features_give_the_same_update(tmp_path, method):
    # μ_est (WoI) and the world-model latent (DWL) are computed once per update instead of once per
    # minibatch; the trained parameters must not change.
    runs = {}
    for cache in (True, False):
        trainer = Trainer(tiny(method=method), tmp_path / f"{method}{cache}", quiet=True)
        trainer.alg.cache_detached_features = cache
        trainer.learn(2)
        runs[cache] = trainer.alg.actor.state_dict()
        assert "detached_features" not in trainer.alg.storage.observations.keys()
    # The cached pass sums in another order; Adam's normalisation magnifies that float32 rounding on
    # near-zero gradients (2e-6 measured on one CPU), while a wrong feature moves weights by ~lr = 1e-3.
    for name, value in runs[True].items():
        assert torch.allclose(value, runs[False][name], atol=2e-5), name


def test_woi_update_takes_the_estimates_made_while_acting(tmp_path):
    # The estimator runs once per rollout step and in the auxiliary minibatches, not once more over the
    # whole rollout in the update; DWL's latent (its normaliser moves while acting) is still recomputed.
    calls = {}
    for method in ("woi", "dwl"):
        trainer = Trainer(tiny(method=method), tmp_path / method, quiet=True)
        module = trainer.alg.actor.estimator if method == "woi" else trainer.alg.actor.world_encoder
        calls[method] = []
        module.register_forward_hook(lambda m, args, out, seen=calls[method]: seen.append(out.shape[0]))
        trainer.learn(1)
    exp = tiny()
    steps, envs = exp.train.num_steps_per_env, exp.env.num_envs
    aux = exp.train.ppo.aux_epochs * exp.train.ppo.aux_mini_batches
    assert calls["woi"] == [envs] * steps + [steps * envs // exp.train.ppo.aux_mini_batches] * aux
    assert steps * envs in calls["dwl"]


def test_resume_with_a_fixed_schedule_uses_the_configured_learning_rate(tmp_path):
    Trainer(tiny(), tmp_path / "r", quiet=True).learn(1)          # adaptive: the rate moved from 1e-3
    exp = tiny()
    exp.train.ppo.schedule, exp.train.ppo.learning_rate = "fixed", 3e-4
    resumed = Trainer(exp, tmp_path / "r", resume=True, quiet=True)
    assert resumed.alg.learning_rate == 3e-4
    assert all(g["lr"] == 3e-4 for g in resumed.alg.optimizer.param_groups)
    resumed.learn(1)
    assert resumed.history[-1]["learning_rate"] == 3e-4


def test_schedule_replays_its_overrides_stage_by_stage_and_resumes_inside_a_stage(tmp_path, monkeypatch):
    from woi.cli import main
    from woi.rl import schedule

    stages = (schedule.Stage(2), schedule.Stage(3, ("env.rewards.scales.termination=-100",)),
              schedule.Stage(5, ("train.ppo.entropy_coef=0.002",)))
    monkeypatch.setitem(schedule.SCHEDULES, "tiny", schedule.Schedule("cpu", stages))
    run = tmp_path / "run"
    common = ["train", "--num-envs", "8", "--steps-per-env", "4", "--save-interval", "1",
              "--run-dir", str(run), "--method", "wo_vlm", "--schedule", "tiny"]
    assert main(common + ["--time-limit", "0.0001"]) == 0      # stops after one iteration, inside stage 1
    first = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert first["iteration"] == 1
    assert first["experiment"]["env"]["rewards"]["scales"]["termination"] == 0
    assert main(common + ["--resume"]) == 0
    ckpts = {i: load_checkpoint(run / "checkpoints" / f"model_{i:05d}.pt") for i in (2, 3, 5)}
    scales = {i: c["experiment"]["env"]["rewards"]["scales"]["termination"] for i, c in ckpts.items()}
    entropy = {i: c["experiment"]["train"]["ppo"]["entropy_coef"] for i, c in ckpts.items()}
    assert scales == {2: 0, 3: -100, 5: -100}                   # overrides accumulate
    assert entropy[2] == entropy[3] != 0.002 and entropy[5] == 0.002
    assert ckpts[5]["method"] == "wo_vlm" and ckpts[5]["env_steps"] == 5 * 8 * 4
    assert main(common + ["--resume"]) == 0                      # complete: nothing more to train
    assert load_checkpoint(run / "checkpoints" / "latest.pt")["iteration"] == 5
    # each stage's resolved config, written when it started; stage 1, resumed on the same config, kept one file
    records = {p.name: json.loads(p.read_text()) for p in (run / "config").glob("*.json")}
    assert sorted(records) == ["stage_01_until_00002.json", "stage_02_until_00003.json", "stage_03_until_00005.json"]
    assert [r["experiment"]["env"]["rewards"]["scales"]["termination"] for _, r in sorted(records.items())] == \
        [0, -100, -100]
    assert records["stage_03_until_00005.json"]["experiment"]["train"]["ppo"]["entropy_coef"] == 0.002
    assert records["stage_03_until_00005.json"]["schedule"] == "tiny"
    plain = [a for a in common if a not in ("--schedule", "tiny")]
    with pytest.raises(SystemExit, match="resume it with --schedule tiny$"):   # would train past the schedule
        main(plain + ["--resume"])
    with pytest.raises(SystemExit, match="drop --iterations"):
        main(common + ["--resume", "--iterations", "3"])
    with pytest.raises(SystemExit, match="tuned for --preset cpu"):
        main(common + ["--resume", "--preset", "paper"])


def test_a_run_keeps_the_stages_it_began_with_when_its_schedule_name_changes_hands(tmp_path, monkeypatch):
    from woi.cli import main
    from woi.rl import schedule

    began = schedule.Schedule("cpu", (schedule.Stage(1), schedule.Stage(3, ("env.rewards.scales.termination=-100",))))
    monkeypatch.setitem(schedule.SCHEDULES, "tiny", began)
    run = tmp_path / "run"
    common = ["train", "--num-envs", "8", "--steps-per-env", "4", "--save-interval", "1",
              "--run-dir", str(run), "--method", "wo_vlm"]
    assert main(common + ["--schedule", "tiny", "--time-limit", "0.0001"]) == 0    # one iteration
    # The recipe moves to another name and a new one takes "tiny": resuming under "tiny" is refused.
    monkeypatch.setitem(schedule.SCHEDULES, "tiny", schedule.Schedule("cpu", (schedule.Stage(3),)))
    monkeypatch.setitem(schedule.SCHEDULES, "tiny_then", began)
    with pytest.raises(SystemExit, match="schedule 'tiny_then''s today: resume it with --schedule tiny_then"):
        main(common + ["--schedule", "tiny", "--resume"])
    assert main(common + ["--schedule", "tiny_then", "--resume"]) == 0
    final = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert final["iteration"] == 3 and final["experiment"]["env"]["rewards"]["scales"]["termination"] == -100
    monkeypatch.delitem(schedule.SCHEDULES, "tiny_then")
    with pytest.raises(SystemExit, match="no schedule has today"):
        main(common + ["--schedule", "tiny", "--resume"])


def test_plain_run_trains_its_iterations_and_a_resume_adds_more(tmp_path):
    from woi.cli import main

    run = tmp_path / "run"
    common = ["train", "--num-envs", "8", "--steps-per-env", "4", "--save-interval", "1", "--run-dir", str(run)]
    assert main(common + ["--iterations", "2", "--set", "env.rewards.scales.termination=-100"]) == 0
    assert load_checkpoint(run / "checkpoints" / "latest.pt")["iteration"] == 2
    with pytest.raises(SystemExit, match="already holds a run"):
        main(common + ["--iterations", "1"])
    assert main(common + ["--resume", "--iterations", "1"]) == 0          # counts from the checkpoint
    state = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert state["iteration"] == 3 and state["env_steps"] == 3 * 8 * 4
    assert state["experiment"]["env"]["rewards"]["scales"]["termination"] == -100   # the run's own config
    with pytest.raises(SystemExit, match="--iterations 0: must be >= 1"):
        main(common + ["--resume", "--iterations", "0"])


def test_schedule_stages_must_end_in_order():
    from woi.rl.schedule import Schedule, Stage
    with pytest.raises(ValueError, match=r"increasing iterations >= 1, got \[5, 3\]"):
        Schedule("cpu", (Stage(5), Stage(3)))


def test_the_mixed_ice_recipe_is_the_shipped_woi_recipe_but_for_a_fifth_of_its_ice_stage_on_high_friction():
    from woi.assets.scene import CPU_SCENE
    from woi.envs.friction import sample_fields
    from woi.rl.cli import apply_overrides
    from woi.rl.schedule import get_schedule, overrides_at

    shipped, mixed = get_schedule("cpu_woi_ice").stages, get_schedule("cpu_woi_mixed_ice").stages
    assert mixed[:-1] == shipped[:-1] and mixed[-1].until == shipped[-1].until
    fields = {}
    for name, stages in (("shipped", shipped), ("mixed", mixed)):
        exp = experiment("cpu", "woi")
        apply_overrides(exp, overrides_at(stages, stages[-1].until - 1)[1])
        exp.env.friction.validate()
        field, _ = sample_fields(4000, exp.env.friction, CPU_SCENE.tiles, torch.zeros(4000),
                                 torch.Generator().manual_seed(0))
        assert (field == field[:, :1]).all()                  # one μ per floor in both: no transitions
        fields[name] = field[:, 0]
    assert ((fields["shipped"] >= 0.1) & (fields["shipped"] <= 0.15)).all()
    mu = fields["mixed"]
    ice, high = (mu >= 0.1) & (mu <= 0.15), (mu >= 0.6) & (mu <= 1.0)
    assert (ice | high).all()
    assert abs(high.float().mean().item() - 0.2) < 0.03       # a fifth of the floors on high friction


def test_a_cpu_schedule_carries_over_to_the_waist_preset_but_not_to_the_paper_preset():
    from woi.rl.schedule import get_schedule
    schedule = get_schedule("shipped_cpu_ablations")
    assert schedule.fits("cpu") and schedule.fits("cpu_waist")   # cpu_waist: cpu's envs, steps and dt
    assert not schedule.fits("paper")


def test_the_cpu_network_is_the_shipped_policys_and_the_base_overrides_give_table_3s():
    from dataclasses import asdict

    from woi.configs.presets import CPU_BASE_NETWORK_OVERRIDES
    from woi.rl.checkpoint import SHIPPED_POLICY
    from woi.rl.cli import apply_overrides
    from woi.rl.schedule import get_schedule

    def network(exp_dict):
        model = exp_dict["train"]["model"]
        sizes = {k: list(model[k]) if k.endswith("dims") else model[k]
                 for k in ("latent_dim", "estimator_hidden", "hidden_dims", "critic_hidden_dims")}
        return sizes | {"window": exp_dict["env"]["observations"]["estimator_history_length"]}

    def sizes_of(exp):
        return network({"train": asdict(exp.train), "env": asdict(exp.env)})

    # the shipped WoI policy is the preset's network; its recipe's first stage lengthens the estimator window
    shipped_woi = experiment("cpu", "woi")
    apply_overrides(shipped_woi, list(get_schedule("shipped_cpu_woi").stages[0].overrides))
    assert network(load_checkpoint(SHIPPED_POLICY)["experiment"]) == sizes_of(shipped_woi)
    ablation = experiment("cpu", "wo_vlm")
    shipped_ablation = network(load_checkpoint(SHIPPED_POLICY.parent / "cpu_wo_vlm.pt")["experiment"])
    assert sizes_of(ablation) != shipped_ablation
    apply_overrides(ablation, list(CPU_BASE_NETWORK_OVERRIDES))
    assert sizes_of(ablation) == shipped_ablation
    # the baselines keep the base MLPs they shipped with
    assert network(load_checkpoint(SHIPPED_POLICY.parent / "cpu_legged_gym.pt")["experiment"])["hidden_dims"] == \
        list(experiment("cpu", "legged_gym").train.model.hidden_dims)


# Settings that say how a run ran, not what it learned from: threads, its seed (the shipped WoI's last
# stages were a --reseed branch), and the periodic evaluation (it forks the RNG: training is the same).
RUN_SETTINGS = {"train.update_threads", "env.nthread", "train.seed", "env.seed", "train.eval_interval",
                "train.eval_episodes"}


def _shipped_recipes():
    from woi.rl.schedule import SCHEDULES
    return [(name, *ship.split(" --method ")) for name, s in SCHEDULES.items() for ship in s.ships]


def test_every_shipped_policy_has_one_named_recipe():
    from woi.rl.checkpoint import SHIPPED_POLICY
    shipped = sorted(p.name for p in SHIPPED_POLICY.parent.glob("*.pt"))
    recipes = sorted(checkpoint for _, checkpoint, _ in _shipped_recipes())
    assert recipes == shipped      # each shipped policy is in exactly one schedule's `ships`


@pytest.mark.parametrize("name, checkpoint, method", _shipped_recipes())
def test_shipped_checkpoint_is_its_recipes_config(name, checkpoint, method):
    """The recipe, replayed on today's preset, gives the config the shipped checkpoint saved, field for field
    (but for how the run ran, and fields added to the code after it was trained)."""
    from woi.rl.checkpoint import SHIPPED_POLICY
    from woi.rl.cli import apply_overrides
    from woi.rl.experiment import experiment_dict, experiment_from_dict
    from woi.rl.schedule import get_schedule, overrides_at
    stages = get_schedule(name).stages
    shipped = load_checkpoint(SHIPPED_POLICY.parent / checkpoint)
    assert shipped["method"] == method
    # The schedule is the budget; the shipped checkpoint was selected within it (WoI's at its end).
    assert shipped["iteration"] <= stages[-1].until
    if checkpoint == "cpu_woi.pt":
        assert stages[-1].until == shipped["iteration"]
        assert shipped["lineage"] == []       # trained from scratch, not widened from another run
    exp = experiment(shipped["preset"], method)
    apply_overrides(exp, overrides_at(stages, shipped["iteration"] - 1)[1])
    _, added_since = experiment_from_dict(shipped["experiment"], checkpoint)

    def flat(tree, prefix=""):
        out = {}
        for key, value in tree.items():
            if isinstance(value, dict) and key != "scales":
                out |= flat(value, f"{prefix}{key}.")
            else:
                out[prefix + key] = list(value) if isinstance(value, tuple) else value
        return out
    want, got = flat(experiment_dict(exp)), flat(shipped["experiment"])
    def added(key: str) -> bool:   # a field, or a whole group of fields, the code gained after the run
        return any(key == a or key.startswith(a + ".") for a in added_since)
    differ = {k: (want.get(k), got.get(k)) for k in set(want) | set(got)
              if want.get(k) != got.get(k) and k not in RUN_SETTINGS and not added(k)}
    assert differ == {}
    assert overrides_at(stages, stages[-1].until) is None


def test_a_schedule_that_continues_a_trained_run_refuses_to_start_one(tmp_path):
    from woi.cli import main
    with pytest.raises(SystemExit, match="continues a trained run at iteration 5650"):
        main(["train", "--preset", "cpu", "--method", "woi", "--run-dir", str(tmp_path / "r"),
              "--schedule", "cpu_woi_from_wo_vlm"])
    assert not (tmp_path / "r").exists()      # refused before anything is written


def test_dwl_schedule_widens_from_leggedgyms_range_to_dwls():
    from woi.envs.friction import mu_low
    from woi.rl.cli import apply_overrides
    from woi.rl.schedule import get_schedule, overrides_at

    stages = get_schedule("shipped_cpu_dwl").stages
    exp = experiment("cpu", "dwl")
    steps_per_iteration = exp.train.num_steps_per_env   # the curriculum counts vector-env steps
    apply_overrides(exp, overrides_at(stages, 2058)[1])
    friction = exp.env.friction
    assert tuple(friction.mu_range) == (0.2, 2.0)
    # where the narrow stage left off (≈ 0.5), then down to DWL's 0.2 within ~400 iterations
    assert mu_low(friction, 2058 * steps_per_iteration) == pytest.approx(0.49, abs=0.01)
    assert mu_low(friction, 2500 * steps_per_iteration) == pytest.approx(0.2)


def test_set_switches_on_an_opt_in_reward_term_but_refuses_unknown_keys():
    from woi.configs.presets import experiment
    from woi.rl.cli import apply_overrides

    exp = experiment("cpu", "woi")
    assert "feet_clearance" not in exp.env.rewards.scales
    apply_overrides(exp, ["env.rewards.scales.feet_clearance=-1.5"])
    assert exp.env.rewards.scales["feet_clearance"] == -1.5
    with pytest.raises(ValueError, match="no key 'feet_clearence'"):
        apply_overrides(exp, ["env.rewards.scales.feet_clearence=-1.5"])


def test_reseed_branches_a_resumed_run_repeatably(tmp_path):
    import shutil

    from woi.cli import main

    base = tmp_path / "base"
    common = ["train", "--num-envs", "8", "--steps-per-env", "4", "--save-interval", "1"]
    assert main(common + ["--run-dir", str(base), "--iterations", "1"]) == 0
    for name in ("same", "b1", "b1_again"):
        shutil.copytree(base, tmp_path / name)
    assert main(common + ["--run-dir", str(tmp_path / "same"), "--resume", "--iterations", "1"]) == 0
    for name in ("b1", "b1_again"):
        assert main(common + ["--run-dir", str(tmp_path / name), "--resume", "--iterations", "1",
                              "--reseed", "1"]) == 0

    def second(name):
        state = load_checkpoint(tmp_path / name / "checkpoints" / "latest.pt")
        assert state["iteration"] == 2 and state["env_steps"] == 2 * 8 * 4   # the counters carry on
        return load_history(tmp_path / name)[-1]["loss/value"], state["experiment"]["train"]["seed"]

    assert second("b1") == second("b1_again")            # a branch is repeatable
    assert second("b1")[1] == 1 and second("same")[1] == 0
    assert second("b1")[0] != second("same")[0]          # and draws other samples than the continuation
    with pytest.raises(SystemExit, match="--reseed 1: only with --resume"):
        main(common + ["--run-dir", str(tmp_path / "new"), "--reseed", "1"])


@pytest.mark.parametrize("method", ["dwl", "woi"])
def test_ppo_starts_each_update_from_the_rollouts_policy(tmp_path, method):
    """The auxiliary update (world model, estimator) must not move the policy PPO measures against its
    rollout: before the first PPO step the KL to the rollout's policy is zero. (With the auxiliary step
    first, DWL's latent moved under the rollout and the first KL was 0.03-0.045, above 2 x desired_kl,
    so the adaptive learning rate sat at its floor for the whole run.)"""
    trainer = Trainer(tiny(method=method), tmp_path / "r", quiet=True)
    actor = trainer.alg.actor
    # rsl_rl's running observation statistics also move between acting and updating (by design, and by
    # little once their counts are large): held still here, so that the auxiliary step is the only suspect.
    actor.update_normalization = lambda obs: None
    first_kl, real_kl = [], actor.get_kl_divergence

    def recording_kl(old, new):
        kl = real_kl(old, new)
        first_kl.append(float(kl.mean()))
        return kl

    actor.get_kl_divergence = recording_kl
    for _ in range(3):
        first_kl.clear()
        trainer.learn(1)
        assert first_kl[0] < 1e-7, first_kl[:3]
        assert max(first_kl) > 1e-7          # and PPO's own steps do move it


def test_shuffled_once_storage_yields_rsl_rls_minibatches(tmp_path):
    """The storage's generator gathers the permuted rollout once; its minibatches must be rsl_rl's, in
    rsl_rl's order, from the same random draw."""
    from rsl_rl.storage import RolloutStorage

    from woi.rl.ppo import ShuffledOnceStorage

    trainer = Trainer(tiny(), tmp_path / "r", quiet=True)
    storage = trainer.alg.storage
    assert type(storage) is ShuffledOnceStorage
    trainer.learn(1)                                 # a filled rollout stays in the buffers after the update
    with torch.inference_mode():                     # distinct values in every field (inference-tensor buffers)
        for name in ("values", "returns", "advantages", "actions_log_prob"):
            getattr(storage, name).copy_(torch.randn_like(getattr(storage, name)))
    batches = {}
    for generator in (ShuffledOnceStorage.mini_batch_generator, RolloutStorage.mini_batch_generator):
        torch.manual_seed(3)
        batches[generator] = list(generator(storage, 4, 2))
    ours, theirs = batches.values()
    assert len(ours) == len(theirs) == 8
    for a, b in zip(ours, theirs):
        for key in b.observations.keys():
            assert torch.equal(a.observations[key], b.observations[key]), key
        for name in ("actions", "values", "advantages", "returns", "old_actions_log_prob"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name
        assert all(torch.equal(p, q) for p, q in zip(a.old_distribution_params, b.old_distribution_params))
    assert not torch.equal(ours[0].actions, ours[1].actions)   # distinct minibatches, not one repeated


def test_adam_stays_fused_after_a_resume_from_an_unfused_checkpoint(tmp_path):
    trainer = Trainer(tiny(), tmp_path / "r", quiet=True)
    trainer.learn(1)
    state = trainer.state_dict()
    for key in ("optimizer_state_dict", "aux_optimizer_state_dict"):   # as saved before the fused kernel
        for group in state["alg"][key]["param_groups"]:
            group["fused"] = None
    resumed = Trainer(tiny(), tmp_path / "r2", quiet=True)
    resumed._resume(state)
    for optimizer in (resumed.alg.optimizer, resumed.alg.aux_optimizer):
        assert all(group["fused"] for group in optimizer.param_groups)
    resumed.learn(1)
