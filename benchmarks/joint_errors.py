"""Where a network's error sits: per motion kind, the joints with the largest mean position
error, the network's (ungated, torch) beside interpolation's, on one split of a cache.

    .venv/bin/python benchmarks/joint_errors.py runs/long2/best.pt --data cache/both.npz --split test --kinds wave

Windows of 2 + N + 2 frames every 10 frames; the error of a joint is its mean distance (cm)
from the truth over the N frames and the windows of the kind. A research script: it reads a
checkpoint and a cache, and writes nothing.
"""

import argparse

import numpy as np
import torch

from qtg_export import calibration, checkpoint, dataset


def joint_errors(model, ds, split, n, rng):
    """``(kinds (W,), network (W, J), interpolation (W, J))``: per window, each joint's mean
    position error (cm) over the transition (interpolation: the gate at 0)."""
    cases = calibration.Cases(model, ds, split, n, 10, 10 ** 9, rng)
    parents = [int(p) for p in ds.parents]
    with torch.no_grad():
        net, interp = (calibration.gated_joint_errors(model, cases, parents, g).mean(dim=1).numpy()
                       for g in (None, torch.zeros(len(cases))))
    return cases.kinds, net, interp


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", help="a QTG checkpoint (qtg train)")
    ap.add_argument("--data", required=True, help="dataset cache (qtg prepare)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--length", type=int, default=30)
    ap.add_argument("--kinds", default="", help="only kinds whose name contains this (default: all)")
    ap.add_argument("--top", type=int, default=6, help="joints listed per kind (default 6)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    model = checkpoint.build_model(checkpoint.load(a.checkpoint, kind="qtg"), a.checkpoint)
    ds = dataset.load(a.data)
    kinds, net, interp = joint_errors(model, ds, a.split, a.length, np.random.default_rng(0))
    print(f"{a.checkpoint}, split {a.split} of {a.data}, {a.length} frames; per joint: network / interpolation, cm")
    for kind in np.unique(kinds):
        if a.kinds not in kind:
            continue
        sel = kinds == kind
        e, i = net[sel].mean(axis=0), interp[sel].mean(axis=0)
        top = np.argsort(-e)[:a.top]
        print(f"{kind} ({sel.sum()} windows; all joints {e.mean():.2f} / {i.mean():.2f}): "
              + ", ".join(f"{ds.joint_names[j]} {e[j]:.2f} / {i[j]:.2f}" for j in top))


if __name__ == "__main__":
    main()
