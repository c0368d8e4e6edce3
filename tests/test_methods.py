"""The method table of qtg demo and qtg bench (export/methods.py)."""

import numpy as np

import qtg_runtime
from qtg_export import methods
from qtg_runtime import baselines


def context(J, batch=3):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(batch, 2, J, 4))
    q[..., 0] += 4.0
    return rng.normal(size=(batch, 2, 3)), q, rng.normal(size=(batch, 2, 3)) + [0, 0, 100], q


def test_the_methods_at_the_models_length_are_the_functions_themselves():
    model = qtg_runtime.load_model()
    got = methods.transition_methods(model)
    assert list(got) == ["qtg", "interpolation", "inertialization"]
    assert got["qtg"] == model.generate_transition
    assert got["interpolation"] is baselines.interpolation and got["inertialization"] is baselines.inertialization


def test_another_length_is_bound():
    model = qtg_runtime.load_model()
    ctx = context(model.num_joints)
    for name, fn in methods.transition_methods(model, length=12).items():
        root, rot = fn(*ctx)
        assert root.shape == (3, 12, 3) and rot.shape == (3, 12, model.num_joints, 4), name
    interp = methods.transition_methods(model, length=12)["interpolation"](*ctx)
    np.testing.assert_array_equal(interp[1], baselines.interpolation(*ctx, length=12)[1])
