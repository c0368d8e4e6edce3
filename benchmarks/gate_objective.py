"""Experiment: the gate fitted for each kind's ratio of mean errors instead of each window's ratio.

    .venv/bin/python benchmarks/gate_objective.py runs/anneal-e/best.pt --data cache/both.npz

``qtg calibrate`` fits the gate to the mean over windows of each window's error over
interpolation's (plus the excess over 1): a still pose whose interpolation is off by 2 mm
counts as much as a run off by 12 cm. The goals are per kind (its mean error over
interpolation's mean error) and per window (the share worse than interpolation). Here the
gate is fitted both ways, on the same calibration windows as ``qtg calibrate`` (the holdout
and val splits at 5-60 frames, at most 300 windows per set, seed 0, 250 Adam steps):
``window`` is the shipped loss; ``kind`` is, per set, the mean over its kinds of their ratio
of mean errors, plus the same mean excess of each window's ratio over 1 (``worse_weight``
1). Printed per fit: per split and kind at 10 / 30 / 60 frames the ratio of mean errors to
interpolation's and the share of windows worse, and per split and length the mean of the
per-kind ratios and the share of windows worse. Torch, no foot clean-up, the val and
holdout splits only (the test split is for a gate that ships). A research script: nothing
ships from it.

Run on the network shipped on 2026-12-17 (``runs/anneal-e/best.pt``, e519f4e6,
``benchmarks/results/2026-12-17-gate-objective.txt``): the per-kind loss lowers the mean of
the val kinds' ratios by 0.013 at 10 frames and by at most 0.002 at 20-45 frames (0.001 higher
at 60), and leaves more windows worse at 5-45 frames (val 14.3 against 11.7% at 5, holdout 18.7
against 17.7% at 30): the trade line of the gate's other levers, not a better gate.
"""

import time

import numpy as np
import torch

from qtg_export import calibration as cal

from gate_novelty import setup


def kind_loss(errors, cases):
    """Per set: the mean over its kinds of their ratio of mean errors, plus the mean excess over 1 of each window's ratio."""
    interp = cases.interp.clamp_min(1e-3)
    ratios = [errors[k].sum() / interp[k].sum() for k in cases.kind_masks]
    return torch.stack(ratios).mean() + torch.relu(errors / interp - 1.0).mean()


def report(name, model, sets, feats, parents, weight, bias, gate=None):
    """Per split and kind, and per split and length, the fitted gate's figures (``gate(f, weight,
    bias)``, default the shipped form ``sigmoid(f @ weight + bias)``)."""
    gate = gate or (lambda f, w, b: torch.sigmoid(f @ w + b))
    rows, lengths = {}, {}
    for cases, f in zip(sets, feats):
        with torch.no_grad():
            e = cal.gated_error(model, cases, parents, gate(f, weight, bias)).numpy()
        interp = cases.interp.numpy()
        per_kind = []
        for k in np.unique(cases.kinds):
            s = cases.kinds == k
            per_kind.append(e[s].sum() / interp[s].sum())
            if cases.n in (10, 30, 60):
                rows.setdefault((cases.split, k), []).append(f"{per_kind[-1]:.3f} · {np.mean(e[s] > interp[s]):.2f}")
        lengths[(cases.split, cases.n)] = f"{np.mean(per_kind):.3f} · {np.mean(e > interp):.3f}"
    print(f"## {name}: weight {[round(float(x), 3) for x in weight]} bias {float(bias):.3f}")
    print("per kind, ratio of mean errors · share of windows worse, at 10 / 30 / 60 frames")
    for (split, k), cells in sorted(rows.items()):
        print(f"  {split:8s} {k:22s} " + " / ".join(cells))
    print("per split and length: mean of per-kind ratios · share of windows worse")
    for (split, n), cell in sorted(lengths.items()):
        print(f"  {split:8s} {n:3d}  {cell}")


def main():
    t0 = time.perf_counter()
    a, model, ds, parents, rng, sets = setup(__doc__.splitlines()[0])
    for cases in sets:
        cases.kind_masks = [torch.as_tensor(cases.kinds == k) for k in np.unique(cases.kinds)]
    with torch.no_grad():
        feats = [cal.features_of(model, c) for c in sets]
    print(f"# python benchmarks/gate_objective.py {a.checkpoint} --data {a.data} --steps {a.steps}")
    for name, loss in (("window (qtg calibrate's loss)", None), ("kind", kind_loss)):
        weight, bias, _ = cal.fit_gate(model, sets, feats, parents, a.steps, loss=loss)
        report(name, model, sets, feats, parents, weight, bias)
    print(f"# {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
