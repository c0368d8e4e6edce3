"""Experiment: a gate that can let the whole correction through, ``min(1, c * sigmoid(w . f + b))``, its scale fitted.

    .venv/bin/python benchmarks/gate_reach.py runs/anneal-e/best.pt --data cache/both.npz

The shipped gate ``sigmoid(w . f + b)`` never reaches 1, so it always takes part of a
correction that helps (``walk`` at 30 frames: mean gate 0.87, where interpolation's error is
large). ``benchmarks/gate_scale.py`` scaled a fitted gate afterwards (``min(1, c g)``) and
moved along the trade line; here the scale ``c = exp(s)`` is fitted with the gate's eight
numbers, by ``qtg calibrate``'s loss on its calibration windows (the holdout and val splits at
5-60 frames, at most 300 windows per set, seed 0, ``--steps`` Adam steps; ``s`` starts at 0,
``c = 1``, the shipped form). Printed for both fits, the shipped form's and this one: the
final loss, the numbers, and as ``benchmarks/gate_objective.py`` prints them, per split and
kind at 10 / 30 / 60 frames the ratio of mean errors to interpolation's and the share of
windows worse, per split and length the mean of the per-kind ratios and the share worse.
Torch, no foot clean-up, the val and holdout splits only. A research script: nothing ships
from it.

Run on the network shipped on 2026-12-17 (``runs/anneal-e/best.pt``, e519f4e6,
``benchmarks/results/2026-12-17-gate-reach.txt``): the fit settles at ``c = 1.35``, loss 0.5402
against the shipped form's 0.5418, every kind's ratio within 0.02 of the shipped form's and the
held-out wave's worse windows unchanged (29% at 30 frames): no better gate.
"""

import time

import torch

from qtg_export import calibration as cal

from gate_novelty import setup
from gate_objective import report


def reach_gate(f, w, b):
    """``min(1, exp(w[-1]) sigmoid(f[..., :-1] @ w[:-1] + b))``: the last weight is the log
    scale (the features' last column, a constant, is not used)."""
    return torch.clamp(torch.exp(w[-1]) * torch.sigmoid(f[..., :-1] @ w[:-1] + b), max=1.0)


def main():
    t0 = time.perf_counter()
    a, model, ds, parents, rng, sets = setup(__doc__.splitlines()[0])
    with torch.no_grad():
        feats = [cal.features_of(model, c) for c in sets]
    padded = [torch.cat([f, torch.ones(f.shape[:-1] + (1,))], dim=-1) for f in feats]
    print(f"# python benchmarks/gate_reach.py {a.checkpoint} --data {a.data} --steps {a.steps}")
    for name, fs, gate in (("sigmoid (the shipped form)", feats, None), ("min(1, c sigmoid)", padded, reach_gate)):
        weight, bias, history = cal.fit_gate(model, sets, fs, parents, a.steps, gate=gate)
        extra = f", scale c = {float(torch.exp(weight[-1])):.3f}" if gate else ""
        print(f"# {name}: final loss {history[-1][1]:.5f}{extra}")
        report(name, model, sets, fs, parents, weight, bias, gate)
        print(flush=True)
    print(f"# {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
