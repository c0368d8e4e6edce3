"""qtg_runtime: neural animation transitions in pure NumPy.

Imports numpy and the standard library only. Quaternions are (w, x, y, z);
see :mod:`qtg_runtime.quat` for the convention.
"""

__version__ = "0.1.0"
