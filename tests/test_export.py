"""woi export: ONNX and TorchScript of the deterministic actor give the checkpoint's actions, and the
metadata (sidecar and ONNX metadata_props) describes the policy the runtime must drive."""

import json

import numpy as np
import pytest
import torch
from deploy_helpers import tiny_checkpoint, tiny_export
from tensordict import TensorDict

from woi.assets import g1, scene
from woi.envs import observations as ob
from woi.rl.export import onnx_metadata, random_inputs
from woi.rl.policy import load_policy


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory), tiny_export(tmp_path_factory)


def test_files_and_metadata(exported):
    ckpt, (onnx_path, ts_path, json_path) = exported
    for p in (onnx_path, ts_path, json_path):
        assert p.is_file() and p.stat().st_size > 0, p
    meta = json.loads(json_path.read_text())
    cfg = scene.CPU_SCENE
    assert meta["preset"] == "cpu" and meta["method"] == "woi"
    assert meta["joint_names"] == list(g1.G1_LEG_JOINTS)
    np.testing.assert_allclose(meta["default_joint_pos"], cfg.default_joint_pos())
    specs = [g1.joint_spec(j, "unitree_rl_gym") for j in g1.G1_LEG_JOINTS]
    np.testing.assert_allclose(meta["kp"], [s.kp for s in specs])
    np.testing.assert_allclose(meta["kd"], [s.kd for s in specs])
    np.testing.assert_allclose(meta["effort_limit"], [s.effort_limit for s in specs])
    assert meta["kp"][3] == 150.0                      # knee, unitree_rl_gym
    assert meta["control_dt"] == pytest.approx(0.02) and meta["action_scale"] == 0.25
    shapes = {i["name"]: i["shape"] for i in meta["inputs"]}
    assert shapes == {"policy": [ob.actor_dim(12)], "history": [3, 12, meta["history_length"]],
                      "mu_pred": [1], "estimator": [meta["estimator_history_length"], ob.estimator_dim(12)]}
    terms = [t["term"] for t in meta["inputs"][0]["terms"]]
    assert terms == [t.__name__ for t in ob.ACTOR_TERMS]
    assert sum(t["dim"] for t in meta["inputs"][0]["terms"]) == ob.actor_dim(12)
    assert meta["outputs"] == ["actions", "mu_est"]
    # The .onnx carries the same metadata.
    assert onnx_metadata(onnx_path) == meta


def test_onnx_runtime_matches_torch_on_random_inputs(exported):
    import onnxruntime as ort

    ckpt, (onnx_path, ts_path, json_path) = exported
    meta = json.loads(json_path.read_text())
    policy = load_policy(ckpt)
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    assert names == ["policy", "history", "mu_pred", "estimator"]
    assert all(i.shape[0] == "batch" for i in session.get_inputs())      # dynamic batch axis
    traced = torch.jit.load(str(ts_path))
    for batch in (1, 7):
        x = random_inputs(meta, batch, seed=batch)
        actions, mu_est = session.run(None, x)
        obs = TensorDict({k: torch.from_numpy(v) for k, v in x.items()}, batch_size=[batch])
        ref = policy.act(obs).numpy()
        ref_mu = policy.estimate_friction(obs).numpy()
        assert actions.shape == (batch, 12) and mu_est.shape == (batch, 1)
        np.testing.assert_allclose(actions, ref, atol=1e-5, rtol=1e-4)
        np.testing.assert_allclose(mu_est, ref_mu, atol=1e-5, rtol=1e-4)
        ts_actions, ts_mu = traced(*(torch.from_numpy(x[n]) for n in names))
        np.testing.assert_allclose(ts_actions.numpy(), ref, atol=1e-5, rtol=1e-4)
        np.testing.assert_allclose(ts_mu.numpy(), ref_mu, atol=1e-5, rtol=1e-4)
    # Not a constant network: different inputs give different actions.
    a = session.run(None, random_inputs(meta, 1, seed=10))[0]
    b = session.run(None, random_inputs(meta, 1, seed=11))[0]
    assert np.abs(a - b).max() > 1e-3


def test_runtime_spec_from_export_equals_spec_from_checkpoint(exported):
    from woi.deploy.runtime import RuntimeSpec

    ckpt, (onnx_path, _, json_path) = exported
    a = RuntimeSpec.from_policy(load_policy(ckpt))
    for b in (RuntimeSpec.from_file(onnx_path), RuntimeSpec.from_file(json_path)):
        assert b.joint_names == a.joint_names and b.input_shapes == a.input_shapes
        for f in ("default_joint_pos", "kp", "kd", "effort_limit"):
            np.testing.assert_array_equal(getattr(b, f), getattr(a, f))
        assert (b.action_scale, b.control_dt, b.gait_period_s, b.command_scale) == \
            (a.action_scale, a.control_dt, a.gait_period_s, a.command_scale)


def test_cli_routes_export():
    from woi.cli import build_parser

    args = build_parser().parse_args(["export", "model.pt", "--out", "somewhere"])
    assert (args.checkpoint, args.out, args.func.__name__) == ("model.pt", "somewhere", "_export")


@pytest.mark.parametrize("method", ["legged_gym", "dwl"])
def test_shipped_baselines_export_and_match_torch(method, tmp_path):
    """The baselines deploy too: the LeggedGym-style actor is rsl_rl's plain MLPModel (one flat
    `policy` input), DWL-style's reads `policy` and `history`."""
    import onnxruntime as ort

    from woi.rl.export import export_policy

    ckpt = f"src/woi/checkpoints/cpu_{method}.pt"
    onnx_path, _, json_path = export_policy(ckpt, tmp_path)
    meta = json.loads(json_path.read_text())
    expected = ["policy"] if method == "legged_gym" else ["policy", "history"]
    assert [i["name"] for i in meta["inputs"]] == expected and meta["outputs"] == ["actions"]
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    policy = load_policy(ckpt)
    x = random_inputs(meta, 5, seed=3)
    (actions,) = session.run(None, x)
    ref = policy.act(TensorDict({k: torch.from_numpy(v) for k, v in x.items()}, batch_size=[5])).numpy()
    assert actions.shape == (5, 12)
    np.testing.assert_allclose(actions, ref, atol=1e-5, rtol=1e-4)
