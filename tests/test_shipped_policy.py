"""The shipped policy still walks: a change to observations, rewards, physics or the checkpoint format that
voids the README's results fails here, not in a user's hands.

The evaluation is the paper's protocol (woi.eval.runner, 1000 control steps, 5 m target, seed 0) on fewer
episodes. Each threshold sits under the 1000-episode figure of results/episodes_1000/table2.json (the
README's table) by enough that the binomial spread of a short run cannot fail it by chance: with success
probability p, a run of n episodes falls under k successes with probability P(X < k | n, p). We take p a
point under the README's figure (99.7 % on μ = 1.0, 94.9 % on 1.0 → 0.1, 93.6 % on μ = 0.1):

- fast, n = 100: μ = 1.0 ≥ 95 % (p = 0.987: P = 2e-3; 7e-7 at the measured 0.997);
  1.0 → 0.1 ≥ 85 % (p = 0.939: P = 4e-4; 5e-5 at the measured 0.949).
- slow, n = 200: μ = 1.0 ≥ 96 % (p = 0.987: P = 1e-3; 1e-8 at 0.997); 1.0 → 0.1 ≥ 88 % (p = 0.939: P = 6e-4)
  and μ = 0.1 ≥ 88 % (p = 0.926: P = 7e-3; 1e-3 at the measured 0.936).

A policy that falls or stands still (what a broken observation or a wrong joint order gives) scores
near 0 and fails every one of them.
"""

import json
from pathlib import Path

import pytest

from woi.eval.config import EvalConfig
from woi.eval.runner import evaluate_policy
from woi.rl.checkpoint import SHIPPED_PAPER_POLICY, SHIPPED_POLICY
from woi.rl.policy import LoadedPolicy, load_policy

TABLE2 = Path(__file__).resolve().parents[1] / "results" / "episodes_1000" / "table2.json"

FAST = {"mu=1.0": 95.0, "1.0->0.1": 85.0}
SLOW = {"mu=1.0": 96.0, "1.0->0.1": 88.0, "mu=0.1": 88.0}


def _success(episodes: int, scenarios: tuple[str, ...], policy: LoadedPolicy | None = None) -> dict[str, float]:
    # Whatever the file's layout (full training state or weights only), load_policy is how every
    # command reads it.
    policy = policy or load_policy(SHIPPED_POLICY)
    cfg = EvalConfig(episodes=episodes, scenarios=scenarios, seed=0)
    runs = evaluate_policy(policy, cfg, num_envs=episodes, show_progress=False)
    return {name: run.metrics.summarize(name).E_succ for name, run in runs.items()}


def test_thresholds_sit_under_the_readme_figures():
    rows = {r["scenario"]: r["E_succ"] for r in json.loads(TABLE2.read_text())["rows"] if r["method"] == "woi"}
    for name, threshold in {**FAST, **SLOW}.items():
        assert threshold <= rows[name] - 3.0, (name, threshold, rows[name])


def test_shipped_policy_walks_on_high_friction_and_across_ice():
    success = _success(100, tuple(FAST))
    for name, threshold in FAST.items():
        assert success[name] >= threshold, f"{name}: {success[name]:.1f} % success, expected ≥ {threshold} %"


@pytest.mark.slow
def test_shipped_policy_walks_at_200_episodes():
    success = _success(200, tuple(SLOW))
    for name, threshold in SLOW.items():
        assert success[name] >= threshold, f"{name}: {success[name]:.1f} % success, expected ≥ {threshold} %"


@pytest.mark.slow
def test_29_dof_policy_drives_every_joint_and_walks_on_high_friction():
    # 99.9 % on μ = 1.0 at 1000 episodes (results/paper_ft4/eval1000_16150): under 45 of 50 has P < 1e-5 at p = 0.97.
    policy = load_policy(SHIPPED_PAPER_POLICY)   # the 29-DoF policy (docs/training/paper.md)
    assert policy.exp.preset == "paper" and len(policy.exp.env.scene.actuated_joints) == 29
    success = _success(50, ("mu=1.0",), policy)
    assert success["mu=1.0"] >= 90.0, f"μ = 1.0: {success['mu=1.0']:.1f} % success, expected ≥ 90 %"
