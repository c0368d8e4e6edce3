"""The runtime imports numpy and the standard library only: importing every
``qtg_runtime`` module must not pull in torch, onnx, onnxruntime, qtg_export or
matplotlib. Runs in a fresh interpreter so nothing the test session imported counts."""

import json
import pkgutil
import subprocess
import sys

import qtg_runtime

FORBIDDEN = ["torch", "onnx", "onnxruntime", "onnxscript", "qtg_export", "matplotlib", "tqdm"]


def runtime_modules():
    """Every submodule of qtg_runtime, found by walking the package (later modules are covered)."""
    names = ["qtg_runtime"]
    for info in pkgutil.walk_packages(qtg_runtime.__path__, prefix="qtg_runtime."):
        names.append(info.name)
    return sorted(names)


def test_runtime_modules_found():
    mods = runtime_modules()
    for expected in ("qtg_runtime.quat", "qtg_runtime.skeleton", "qtg_runtime.bvh", "qtg_runtime.space"):
        assert expected in mods


def test_runtime_imports_no_heavy_packages():
    mods = runtime_modules()
    code = (
        "import importlib, json, sys\n"
        f"mods = {mods!r}\n"
        "for m in mods:\n"
        "    importlib.import_module(m)\n"
        f"bad = sorted(k for k in sys.modules if k.split('.')[0] in {FORBIDDEN!r})\n"
        "print(json.dumps({'imported': mods, 'forbidden': bad}))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"importing the runtime failed:\n{r.stderr}"
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["imported"] == mods
    assert out["forbidden"] == [], f"qtg_runtime pulled in {out['forbidden']}"


def test_plain_import_qtg_runtime():
    code = ("import qtg_runtime, sys; "
            f"bad = [m for m in {FORBIDDEN!r} if m in sys.modules]; "
            "sys.exit('imported: ' + ', '.join(bad) if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr + r.stdout
