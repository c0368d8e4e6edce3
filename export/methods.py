"""The transition methods that ``qtg demo`` and ``qtg bench`` compare, by name.

Every method takes the world-space context of ``generate_transition``:
``past_root (..., 2, 3)``, ``past_rot (..., 2, J, 4)``, ``target_root (..., 2, 3)``,
``target_rot (..., 2, J, 4)``, and returns ``(root (..., N, 3), rot (..., N, J, 4))``
for a transition of ``N`` frames.
"""

import functools

from qtg_runtime import baselines

# The baselines demo and bench compare (from the runtime's one table).
BASELINES = {name: baselines.METHODS[name] for name in ("interpolation", "inertialization")}


def with_length(fn, length, default):
    """``fn`` generating ``length`` frames: ``fn`` itself when ``length`` is its
    ``default``, else ``fn`` with ``length=length`` bound (so a runtime without the
    ``length=`` argument still runs at its own length)."""
    return fn if length == default else functools.partial(fn, length=length)


def transition_methods(model, length=None):
    """``{"qtg": ..., "interpolation": ..., "inertialization": ...}``: the methods
    generating ``length`` frames (default: the model's ``transition_length``);
    ``model`` is a :class:`qtg_runtime.Model`."""
    T = model.transition_length
    length = T if length is None else length
    methods = {"qtg": with_length(model.generate_transition, length, T)}
    methods.update({name: with_length(fn, length, baselines.LENGTH) for name, fn in BASELINES.items()})
    return methods
