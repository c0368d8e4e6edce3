"""QTG training and export side (installed as ``qtg_export``).

Dataset building, training (PyTorch), ONNX/NPZ export and the ``qtg`` command
line live here. The runtime package ``qtg_runtime`` never imports this package.
"""

from qtg_runtime import __version__  # one version for the whole project

__all__ = ["__version__"]
