"""A runtime function of the working tree timed in turns against the same function at a git revision.

    .venv/bin/python benchmarks/ab_revision.py qtg_runtime/baselines.py interpolation --rev HEAD --batch 1 64
    .venv/bin/python benchmarks/ab_revision.py qtg_runtime/baselines.py inertialization --with qtg_runtime/quat.py

For a change that should make a function faster and leave its output alone: the module
``path`` is loaded twice, as it is and as ``git show REV:path`` has it (as a module of the
same package, so its relative imports resolve to the working tree's: only this module is
at the revision), and ``function`` of each is called on the same random world-space
contexts of the shipped model's rig (any function that takes ``generate_transition``'s
context and ``length=``: the baselines; or a method of the module's ``load_model()``,
e.g. ``qtg_runtime/model.py generate_transition``), in turns, round by round, one thread.
``--with`` names other modules of the runtime that the module imports, to be taken at the
revision too (for a change in ``quat.py`` timed through the baselines that call it).
Printed per batch size: the largest difference between the two outputs, then each
version's CPU time per call (median and min over ``--repeat`` rounds) and the ratio of the
medians.
"""

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

import qtg_runtime
from qtg_runtime import model as runtime_model, quat


def load_at(path, rev):
    """The module ``path`` as the git revision ``rev`` has it, in its package."""
    try:
        text = subprocess.run(["git", "show", f"{rev}:{path}"], capture_output=True, text=True, check=True).stdout
    except subprocess.CalledProcessError as e:
        sys.exit(f"git show {rev}:{path}: {e.stderr.strip()}")
    package = ".".join(Path(path).with_suffix("").parts[:-1])
    tmp = Path(tempfile.mkdtemp()) / Path(path).name
    tmp.write_text(text)
    spec = importlib.util.spec_from_file_location(f"{package}._at_revision_{Path(path).stem}", tmp)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("path", help="a module of the runtime, e.g. qtg_runtime/baselines.py")
    p.add_argument("function", help="a function of that module that takes generate_transition's context")
    p.add_argument("--rev", default="HEAD", help="the git revision to compare with (default HEAD)")
    p.add_argument("--batch", type=int, nargs="+", default=[1, 64])
    p.add_argument("--length", type=int, default=30)
    p.add_argument("--repeat", type=int, default=21)
    p.add_argument("--with", dest="also", nargs="+", default=[], metavar="MODULE",
                   help="modules of the runtime the module imports, taken at the revision too, e.g. qtg_runtime/quat.py")
    a = p.parse_args()
    if min(a.batch) < 1 or a.repeat < 1 or a.length < 1:
        p.error("--batch, --repeat and --length: expected numbers >= 1")
    for path in [a.path, *a.also]:
        if not Path(path).is_file():
            p.error(f"{path}: no such file")
    name = ".".join(Path(a.path).with_suffix("").parts)
    new = importlib.import_module(name)
    old = load_at(a.path, a.rev)
    for path in a.also:  # the revision's module in place of the working tree's, under every name old imported it by
        here = importlib.import_module(".".join(Path(path).with_suffix("").parts))
        names = [k for k, v in vars(old).items() if v is here]
        if not names:
            p.error(f"--with {path}: {a.path} does not import it")
        there = load_at(path, a.rev)
        for k in names:
            setattr(old, k, there)
    fns = {"working tree": _function(new, a.function), a.rev: _function(old, a.function)}
    if None in fns.values():
        p.error(f"{a.function}: not a function of {a.path} (nor a method of its load_model()) both here and at {a.rev}")
    J = qtg_runtime.load_model().num_joints
    rng = np.random.default_rng(0)
    print(f"# python benchmarks/ab_revision.py {a.path} {a.function} --rev {a.rev} --batch "
          f"{' '.join(map(str, a.batch))} --length {a.length} --repeat {a.repeat}"
          + (f" --with {' '.join(a.also)}" if a.also else ""))
    with threadpool_limits(1):
        for B in a.batch:
            lead = () if B == 1 else (B,)
            context = (rng.normal(0, 50, lead + (2, 3)), quat.normalize(rng.normal(size=lead + (2, J, 4))),
                       rng.normal(0, 50, lead + (2, 3)), quat.normalize(rng.normal(size=lead + (2, J, 4))))
            outs = [f(*context, length=a.length) for f in fns.values()]
            diff = max(float(np.abs(x - y).max()) for x, y in zip(*outs))
            n = max(1, int(0.02 / max(1e-6, _time(fns["working tree"], context, a.length))))
            times = {k: [] for k in fns}
            for _ in range(a.repeat):
                for k, f in fns.items():
                    times[k].append(_time(f, context, a.length, n))
            med = {k: np.median(v) for k, v in times.items()}
            print(f"batch {B:4d}: max difference {diff:.3g}; " + "; ".join(
                f"{k} {med[k] * 1e6:.1f} / {min(v) * 1e6:.1f} us" for k, v in times.items())
                + f"; working tree / {a.rev} {med['working tree'] / med[a.rev]:.2f}")


def _function(module, name):
    """``module.name``, else the method ``name`` of ``module.load_model()``, else None."""
    if hasattr(module, name):
        return getattr(module, name)
    if not hasattr(module, "load_model"):
        return None
    return getattr(module.load_model(runtime_model.default_path()), name, None)  # the shipped model, both times


def _time(f, context, length, n=1):
    start = time.thread_time()
    for _ in range(n):
        f(*context, length=length)
    return (time.thread_time() - start) / n


if __name__ == "__main__":
    main()
