"""train.export: the ONNX and NumPy actors give the JAX actor's actions; bad inputs leave nothing."""

import numpy as np
import pytest

from eval.config import ACTORS
from train import export
from train.checkpoint import load_actor


def _observations(n=10_000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([0, -0.5, -20, 0.3, 0.02, -2.1], [1, 0.5, 366, 11, 5.6, 2.1], (n, 6)).astype(np.float32)


def test_onnx_and_numpy_actors_match_the_jax_actor(tmp_path):
    import jax
    import onnxruntime

    onnx_file, numpy_file = tmp_path / "actor.onnx", tmp_path / "actor.npz"
    export.main([str(ACTORS / "rl"), "--onnx", str(onnx_file), "--numpy", str(numpy_file)])
    obs = _observations()
    policy = load_actor(ACTORS / "rl")[0]
    expected = np.asarray(jax.vmap(policy)(obs))
    session = onnxruntime.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    (got,) = session.run(["action"], {"obs": obs})
    np.testing.assert_allclose(got, expected, atol=1e-5)
    with np.load(numpy_file) as weights:
        np.testing.assert_allclose(export.actor_forward(dict(weights), obs), expected, atol=1e-5)
    assert np.abs(expected).max() <= 1.0 and expected.std(0).min() > 0.01  # real actions, not a constant


def test_a_directory_that_is_not_an_actor_is_refused(tmp_path, capsys):
    (tmp_path / "critic").mkdir()
    with pytest.raises(SystemExit) as info:
        export.main([str(tmp_path / "critic"), "--onnx", str(tmp_path / "a.onnx")])
    assert "not an actor checkpoint" in str(info.value.code) and str(tmp_path / "critic") in str(info.value.code)
    assert not list(tmp_path.glob("a.onnx*"))


def test_an_output_that_cannot_be_written_names_it_and_leaves_nothing(tmp_path):
    target = tmp_path / "missing" / "actor.onnx"
    with pytest.raises(export.ExportError, match="missing/actor.onnx: cannot write here"):
        export.export(ACTORS / "rl", onnx_path=target)
    with pytest.raises(SystemExit):
        export.main([str(ACTORS / "rl")])  # nothing asked for
    assert not (tmp_path / "missing").exists()
