"""The config a user can see and set: `woi train --help` (every field, typed, with its preset's default),
typed `--set` that reaches every config, one-line errors, strict loading of saved configs, the per-stage
records of a run dir, `woi config show / schedules`, and the schedules' names."""

import dataclasses
import json
import shutil
import subprocess
import sys

import pytest

from woi.assets.scene import CPU_SCENE
from woi.cli import main
from woi.configs.presets import METHODS, PRESETS, experiment
from woi.rl.checkpoint import SHIPPED_POLICY
from woi.rl.experiment import (
    RETIRED_FIELDS,
    ConfigError,
    apply_overrides,
    experiment_dict,
    experiment_from_dict,
    write_stage_config,
)


def leaf_paths(tree, prefix=""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from leaf_paths(value, f"{prefix}{key}.")
        else:
            yield prefix + key


def woi(*args, env=None):
    return subprocess.run([sys.executable, "-m", "woi.cli", *args], capture_output=True, text=True, env=env,
                          timeout=120)


def run(capsys, *args) -> tuple[int, str, str]:
    """`woi ARGS` in this process, as the console script runs it: (rc, stdout, stderr)."""
    rc = main(list(args), one_line_errors=True)
    out, err = capsys.readouterr()
    return rc, out, err


def train_help(capsys, *args) -> str:
    with pytest.raises(SystemExit) as stop:
        main(["train", *args, "--help"])
    assert stop.value.code == 0
    return capsys.readouterr().out


def test_train_help_lists_every_config_field_with_its_type_and_the_presets_default(capsys):
    text = train_help(capsys)
    tree = experiment_dict(experiment("cpu", "woi"))
    for path in leaf_paths({"env": tree["env"], "train": tree["train"]}):
        assert "--" + path.replace("_", "-") in text, path
    lines = text.splitlines()
    num_envs = next(i for i, line in enumerate(lines) if "--env.num-envs INT" in line)
    assert "(default: 256)" in " ".join(lines[num_envs:num_envs + 3])
    assert "--env.scene.timestep FLOAT" in text and "--env.friction.mu-range FLOAT FLOAT" in text
    assert "{uniform,log_uniform}" in text and "{mujoco_cpu,mujoco_warp}" in text
    for flag in ("--preset", "--method", "--schedule", "--run-dir", "--resume", "--seed", "--num-envs", "--set",
                 "--iterations", "--time-limit", "--reseed", "--backend", "--steps-per-env", "--update-threads"):
        assert flag in text
    assert "shipped_cpu_woi:" in text       # the schedules, named for what they are
    paper = train_help(capsys, "--preset", "paper").splitlines()
    num_envs = next(i for i, line in enumerate(paper) if "--env.num-envs INT" in line)
    assert "(default: 4096)" in " ".join(paper[num_envs:num_envs + 3])     # the preset's defaults


def test_registering_train_and_config_imports_neither_tyro_nor_torch():
    code = ("import argparse, sys, woi.rl.cli, woi.configs.cli\n"
            "sub = argparse.ArgumentParser().add_subparsers()\n"
            "woi.rl.cli.register(sub); woi.configs.cli.register(sub)\n"
            "print('tyro' in sys.modules, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


@pytest.mark.parametrize("args, expected", [
    (["--set", "env.num_envs=abc"], "env.num_envs = abc: expected int"),
    (["--set", "env.friction.distribution=cubic"], "expected one of 'uniform', 'log_uniform'"),
    (["--set", "env.friction.mu_range=[0.1]"], "env.friction.mu_range = [0.1]: expected tuple[float, float]"),
    (["--set", "env.num_env=3"], "EnvConfig has no field 'num_env'"),
    (["--set", "env.scene.gains=fancy"], "SceneConfig.gains must be 'mjlab' or 'unitree_rl_gym'"),
    (["--set", "env.num_envs"], "expected PATH=VALUE"),
    (["--set", "env.seed=1", "--set", "env.nthread=1"], "--set given 2 times"),
    (["--env.num-envs", "abc"], "--env.num-envs: invalid literal for int()"),
    (["--env.num-env", "3"], "Unrecognized options: --env.num-env"),
    (["--num-envs", "0"], "--num-envs 0: must be >= 1"),
    (["--steps-per-env", "0"], "--steps-per-env 0: must be >= 1"),
    (["--save-interval", "0"], "--save-interval 0: must be >= 1"),
    (["--time-limit", "0"], "--time-limit 0.0: must be a number > 0"),
    (["--schedule", "nope"], "unknown schedule 'nope'"),
])
def test_a_bad_train_argument_is_one_line_and_writes_nothing(tmp_path, capsys, args, expected):
    run = tmp_path / "run"
    assert main(["train", "--run-dir", str(run), *args], one_line_errors=True) == 2     # as the console script
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("woi train: error: "), lines
    assert expected in lines[0]
    assert not run.exists()


def test_the_console_script_reports_a_wrong_type_in_one_line():
    result = woi("train", "--set", "env.num_envs=abc")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "woi train: error: --set env.num_envs = abc: expected int (WOI_DEBUG=1 shows the traceback)"]


def test_resume_of_a_missing_or_foreign_checkpoint_is_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--run-dir", str(run), "--resume"], one_line_errors=True) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert f"--resume: no checkpoint at {run / 'checkpoints' / 'latest.pt'}" in err
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "latest.pt").write_bytes(b"not a checkpoint at all")
    assert main(["train", "--run-dir", str(run), "--resume"], one_line_errors=True) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert "latest.pt is not a woi checkpoint" in err
    shutil.copy(SHIPPED_POLICY, run / "checkpoints" / "latest.pt")       # a policy: no critic, optimiser or RNG
    assert main(["train", "--run-dir", str(run), "--resume"], one_line_errors=True) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "needs a training checkpoint" in err, err


def test_set_is_typed_and_reaches_the_frozen_scene():
    exp = experiment("cpu", "woi")
    apply_overrides(exp, ["env.scene.timestep=0.005", "env.scene.tiles.count=32", "env.friction.mu_range=[0.2,0.4]",
                          "env.oracle.noise_model=default", "env.nthread=null", "train.model.hidden_dims=[64,32]",
                          "env.rewards.scales.termination=-100"])
    assert exp.env.scene.timestep == 0.005 and exp.env.scene.tiles.count == 32
    assert CPU_SCENE.timestep == 0.01 and CPU_SCENE.tiles.count == 64      # the shared preset scene is untouched
    assert exp.env.friction.mu_range == (0.2, 0.4) and exp.env.oracle.noise_model == "default"
    assert exp.env.nthread is None and exp.train.model.hidden_dims == (64, 32)
    assert exp.env.rewards.scales["termination"] == -100.0 and isinstance(exp.env.rewards.scales["termination"], float)
    with pytest.raises(ConfigError, match=r"env.scene.tiles.count = 0: TileConfig.count must be >= 1"):
        apply_overrides(exp, ["env.scene.tiles.count=0"])
    with pytest.raises(ConfigError, match="env.commands.heading_control = 1: expected bool"):
        apply_overrides(exp, ["env.commands.heading_control=1"])
    with pytest.raises(ConfigError, match="env.scene is a group of fields"):
        apply_overrides(exp, ["env.scene=1"])


def test_config_flags_apply_on_top_of_a_stages_overrides_like_set():
    from woi.rl.cli import _experiment, parse_train_args
    args, given = parse_train_args(["--method", "wo_vlm", "--env.rewards.tracking-sigma", "0.7",
                                    "--env.commands.no-heading-control", "--train.ppo.entropy-coef=0.003",
                                    "--env.scene.decimation", "4", "--num-envs", "16", "--set", "env.seed=5"])
    assert given == ["env.rewards.tracking_sigma", "env.commands.heading_control", "train.ppo.entropy_coef",
                     "env.scene.decimation"]
    stage = ["train.ppo.entropy_coef=0.002", "env.rewards.tracking_sigma=0.5", "env.friction.curriculum_steps=0"]
    exp = _experiment(args, given, None, stage)
    assert exp.method == "wo_vlm" and exp.env.oracle.enabled is False
    assert exp.env.rewards.tracking_sigma == 0.7 and exp.train.ppo.entropy_coef == 0.003    # the flags win
    assert exp.env.friction.curriculum_steps == 0                                            # the stage's own
    assert exp.env.commands.heading_control is False and exp.env.scene.decimation == 4
    assert exp.env.num_envs == 16 and exp.env.seed == 5


def test_a_saved_config_with_a_field_the_code_no_longer_has_is_refused(monkeypatch):
    saved = experiment_dict(experiment("cpu", "woi"))
    exp, missing = experiment_from_dict(json.loads(json.dumps(saved)))     # via JSON: lists back to tuples
    assert experiment_dict(exp) == saved and missing == []
    saved["env"]["friction"]["legacy_knob"] = 3
    with pytest.raises(ConfigError, match=r"run\.pt: env\.friction\.legacy_knob = 3 \(a field this version"):
        experiment_from_dict(saved, "run.pt")
    monkeypatch.setitem(RETIRED_FIELDS, "env.friction.legacy_knob", 3)   # removed, today's code behaves as 3
    assert experiment_dict(experiment_from_dict(saved)[0]) == experiment_dict(exp)
    saved["env"]["friction"]["legacy_knob"] = 4
    with pytest.raises(ConfigError, match="legacy_knob = 4 .*it behaves as 3"):
        experiment_from_dict(saved)
    del saved["env"]["friction"]["legacy_knob"]
    saved["env"]["num_envs"] = "many"
    with pytest.raises(ConfigError, match="env.num_envs = 'many': expected int"):
        experiment_from_dict(saved)
    del saved["env"]["rewards"]["tracking_sigma"]
    saved["env"]["num_envs"] = 8
    _, missing = experiment_from_dict(saved)
    assert missing == ["env.rewards.tracking_sigma"]          # added since: the dataclass default


@pytest.mark.parametrize("name", sorted(p.name for p in SHIPPED_POLICY.parent.glob("*.pt")))
def test_every_shipped_policy_loads_with_its_config_read_strictly(name):
    from woi.rl.policy import load_policy
    policy = load_policy(SHIPPED_POLICY.parent / name)
    assert policy.exp.preset in PRESETS and policy.exp.method in METHODS
    def plain(tree):
        return json.loads(json.dumps(tree))
    assert plain(experiment_dict(policy.exp)["env"]["scene"]) == plain(policy.checkpoint["experiment"]["env"]["scene"])


def test_config_show_prints_the_resolved_config_of_a_checkpoint_a_run_dir_and_a_preset(tmp_path, capsys):
    from woi.rl.checkpoint import load_checkpoint
    from woi.rl.policy import experiment_from_checkpoint
    rc, out, err = run(capsys, "config", "show", str(SHIPPED_POLICY))
    assert rc == 0, err
    shipped = load_checkpoint(SHIPPED_POLICY)
    want = json.loads(json.dumps(experiment_dict(experiment_from_checkpoint(shipped))))
    assert json.loads(out) == want
    assert f"iteration {shipped['iteration']}, {shipped['env_steps']} env steps" in err
    _, _, err = run(capsys, "config", "show", str(SHIPPED_POLICY.parent / "cpu_wo_vlm.pt"))
    assert "not in the saved config, so the code's defaults: env.friction.p_ice" in err
    # a run dir before its first checkpoint: its newest stage config
    exp = experiment("cpu", "dwl")
    apply_overrides(exp, ["env.num_envs=12"])
    write_stage_config(tmp_path / "run", "stage_01_until_00010", {"experiment": experiment_dict(exp)}, 0)
    shown = json.loads(run(capsys, "config", "show", str(tmp_path / "run"))[1])
    assert shown["method"] == "dwl" and shown["env"]["num_envs"] == 12
    shown = json.loads(run(capsys, "config", "show", "--preset", "paper", "--method", "legged_gym",
                           "--set", "env.num_envs=8")[1])
    assert shown["preset"] == "paper" and shown["env"]["num_envs"] == 8 and shown["train"]["model"]["actor"] == "mlp"
    rc, _, err = run(capsys, "config", "show", str(tmp_path / "nothing"))
    assert rc == 2 and "no such checkpoint, run dir or config file" in err


def test_a_stage_config_is_kept_and_a_resume_with_another_config_gets_a_new_file(tmp_path):
    record = {"stage": 1, "experiment": experiment_dict(experiment("cpu", "woi"))}
    first = write_stage_config(tmp_path, "stage_01_until_00100", record, 0)
    assert write_stage_config(tmp_path, "stage_01_until_00100", record, 40) == first     # same config: same file
    changed = {**record, "experiment": {**record["experiment"], "method": "wo_vlm"}}
    second = write_stage_config(tmp_path, "stage_01_until_00100", changed, 40)
    assert second.name == "stage_01_until_00100_from_00040.json"
    assert json.loads(first.read_text())["experiment"]["method"] == "woi"                  # never overwritten
    assert json.loads(second.read_text())["experiment"]["method"] == "wo_vlm"


def test_schedules_are_named_for_what_they_are_and_old_names_still_work(capsys):
    from woi.rl.schedule import RENAMED, SCHEDULES, SHIPPED_WOI_CPU, get_schedule, schedule_name_today
    for old, new in RENAMED.items():
        assert get_schedule(old) is SCHEDULES[new] and schedule_name_today(old) == new
        assert f"schedule {old!r} is now called {new!r}" in capsys.readouterr().err
    retired = get_schedule("shipped_woi_cpu")            # a run dir following it resumes on its own stages
    assert retired.stages == SHIPPED_WOI_CPU and "shipped_cpu_ablations" in capsys.readouterr().err
    assert SCHEDULES["shipped_cpu_ablations"].stages[1:] == SHIPPED_WOI_CPU[1:]
    rc, out, _ = run(capsys, "config", "schedules")
    assert rc == 0
    for name in SCHEDULES:
        assert f"\n{name}: " in "\n" + out
    assert "src/woi/checkpoints/cpu_woi.pt --method woi" in out


def test_the_root_config_type_sits_below_the_presets():
    code = ("import sys; import woi.rl.experiment, woi.rl.policy, woi.rl.trainer; "
            "print(sorted(m for m in sys.modules if m.startswith('woi.configs')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    from woi.configs import presets
    from woi.rl.experiment import Experiment
    assert not any(isinstance(v, type) and dataclasses.is_dataclass(v) for k, v in vars(presets).items()
                   if getattr(v, "__module__", "") == presets.__name__)
    assert isinstance(experiment("cpu", "woi"), Experiment)


def test_the_clock_schedule_is_the_shipped_one_but_for_the_clock_and_the_mirror_loss():
    from woi.rl.schedule import SCHEDULES, overrides_at
    clock, shipped = SCHEDULES["cpu_woi_clock"].stages, SCHEDULES["shipped_cpu_woi"].stages
    assert [s.until for s in clock] == [s.until for s in shipped]
    def in_force(stages, iteration):   # path -> value; later overrides win
        return dict(o.split("=", 1) for o in overrides_at(stages, iteration)[1])

    for iteration in (0, 1500, 4000, 6900):
        settled, base = in_force(clock, iteration), in_force(shipped, iteration)
        assert settled["env.rewards.scales.contact"] == "1.0"
        changed = {k for k in settled.keys() | base.keys() if settled.get(k) != base.get(k)}
        assert changed == (set() if iteration < 1050 else
                           {"env.rewards.scales.contact", "train.symmetry.mirror_loss_coeff"})
