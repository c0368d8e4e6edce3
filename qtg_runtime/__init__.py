"""qtg_runtime: neural animation transitions in pure NumPy.

Imports numpy and the standard library only. Quaternions are (w, x, y, z);
see :mod:`qtg_runtime.quat` for the convention.

    import qtg_runtime
    root, rot = qtg_runtime.generate_transition(past_root, past_rot, target_root, target_rot)

uses the shipped model (loaded once, on first use); ``qtg_runtime.load_model(path)``
loads another exported ``.npz``. See :mod:`qtg_runtime.model`.
"""

import threading

from .model import Model, load_model
from .rig import transition_between

__version__ = "0.1.0"
__all__ = ["Model", "load_model", "generate_transition", "transition_between", "default_model", "__version__"]

_default = None
_default_lock = threading.Lock()


def default_model():
    """The shipped model, loaded on first use and then shared (thread-safe)."""
    global _default
    model = _default
    if model is None:
        with _default_lock:
            if _default is None:
                _default = load_model()
            model = _default
    return model


def generate_transition(past_root, past_rot, target_root, target_rot, model=None, **options):
    """The ``N`` frames between two world-space context clips, with ``model`` (default:
    the shipped model). See :meth:`qtg_runtime.model.Model.generate_transition` for the
    shapes, ``past_root (..., 2, 3)``, ``past_rot (..., 2, J, 4)``, the same for the
    target, giving ``(root (..., N, 3), rot (..., N, J, 4))``, and the options:
    ``length=N`` (default 30), ``return_confidence=True`` (also the safety gate's
    weight ``(...,)``), ``plant_feet``. ``model`` is a :class:`Model`: a path is refused
    (load it once with :func:`load_model` and pass the Model)."""
    if model is None:
        model = default_model()
    elif not hasattr(model, "generate_transition"):
        raise ValueError(f"model: expected a qtg_runtime.Model (from qtg_runtime.load_model(path), loaded once), "
                         f"got {type(model).__name__} {model!r}")
    return model.generate_transition(past_root, past_rot, target_root, target_rot, **options)
