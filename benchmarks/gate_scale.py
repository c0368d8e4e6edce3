"""Experiment: what a gate that can reach 1 would give back, without refitting it.

    .venv/bin/python benchmarks/gate_scale.py runs/splice/gated-best.pt --data cache/both.npz

The soft gate is a sigmoid, so it never lets the whole correction through: on the shipped
model's test windows of ``walk`` at 30 frames its mean is 0.85, and because interpolation's
error there is large (11.5 cm), the missing 15% of the correction costs centimetres. Here the
checkpoint's fitted gate ``g`` is replaced by ``min(1, c g)`` for a few scales ``c`` (``c = 1``:
the gate as fitted) and the test split is measured per length: the mean of the per-kind ratios
of MPJPE to interpolation's, the share of windows worse than interpolation, the locomotion
kinds' MPJPE, the held-out ``wave-right-hand`` ratio. Torch, no foot clean-up, the gate not
refitted: it shows the trade such a gate would start from, not what a calibrated one would
reach. A research script: nothing ships from it.

Run on the shipped network (``runs/splice/gated-best.pt``,
``benchmarks/results/2026-12-16-gate-scale.txt``): at 30 frames ``c = 1.2`` brings locomotion
from 2.39 to 2.29 cm (the ungated network's 2.28) for 0.6 points more windows worse than
interpolation (5.6 -> 6.2%), 1.2 points more at 60 frames: the same trade line as the gate's
other levers.
"""

import argparse

import numpy as np
import torch

from qtg_export import calibration, checkpoint, dataset

LOCOMOTION = ("walk", "walk-turn-left", "walk-turn-right", "run")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint", help="a calibrated (gated) checkpoint")
    p.add_argument("--data", required=True, help="the prepared cache (.npz)")
    p.add_argument("--lengths", default="10,30,60")
    p.add_argument("--scales", default="1,1.05,1.1,1.2")
    a = p.parse_args()
    try:  # the loaders' messages name the file and what is wrong
        ds = dataset.load(a.data)
        model = checkpoint.load_model(a.checkpoint, kind="qtg")
    except (OSError, ValueError) as e:
        p.error(str(e))
    if not model.use_gate:
        p.error(f"{a.checkpoint}: no safety gate (calibrate it first)")
    parents = [int(x) for x in ds.parents]
    print(f"{a.checkpoint}, test split of {a.data}; torch, no foot clean-up; gate g -> min(1, c g)")
    for n in (int(x) for x in a.lengths.split(",")):
        # Every test window (stride 10): no window cap, so the random generator draws nothing.
        cases = calibration.Cases(model, ds, "test", n, 10, max_windows=np.inf, rng=np.random.default_rng(0))
        with torch.no_grad():
            g, _ = calibration.gate_of(model, cases, model.gate_weight, model.gate_bias)
        e_interp, kinds = cases.interp.numpy(), cases.kinds
        for c in (float(x) for x in a.scales.split(",")):
            with torch.no_grad():
                e = calibration.gated_error(model, cases, parents, torch.clamp(c * g, max=1.0)).numpy()
            ratios = {k: e[kinds == k].mean() / e_interp[kinds == k].mean() for k in sorted(set(kinds))}
            loc = np.isin(kinds, LOCOMOTION)
            print(f"{n:2d} frames, c {c:4.2f}: mean of per-kind ratios {np.mean(list(ratios.values())):.3f}, "
                  f"windows worse {np.mean(e > e_interp) * 100:4.1f}%, locomotion {e[loc].mean():.3f} cm, "
                  f"walk {e[kinds == 'walk'].mean():.2f} cm, wave-right-hand {ratios.get('wave-right-hand', np.nan):.3f}x")


if __name__ == "__main__":
    main()
