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

from qtg_export import checkpoint, dataset, train
from qtg_export.model import global_positions

LOCOMOTION = ("walk", "walk-turn-left", "walk-turn-right", "run")


def window_errors(pred, truth_pos, offsets, parents):
    """``(B,)`` mean per-joint position error (cm) of pose vectors ``pred (B, n, D)`` against
    global joint positions ``truth_pos (B, n, J, 3)``."""
    return (global_positions(pred, offsets, parents) - truth_pos).norm(dim=-1).mean(dim=(1, 2)).numpy()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint", help="a calibrated (gated) checkpoint")
    p.add_argument("--data", required=True, help="the prepared cache (.npz)")
    p.add_argument("--lengths", default="10,30,60")
    p.add_argument("--scales", default="1,1.05,1.1,1.2")
    a = p.parse_args()
    ds = dataset.load(a.data)
    model = checkpoint.load_model(a.checkpoint, kind="qtg")
    if not model.use_gate:
        p.error(f"{a.checkpoint}: no safety gate (calibrate it first)")
    sigmoid = torch.sigmoid
    print(f"{a.checkpoint}, test split of {a.data}; torch, no foot clean-up; gate g -> min(1, c g)")
    for n in (int(x) for x in a.lengths.split(",")):
        index = ds.window_index("test", 10, n)
        past, truth, target = train.split_context(torch.as_tensor(ds.windows(index=index, length=n)))
        offsets = torch.as_tensor(ds.clip_offsets[index[:, 0]], dtype=torch.float32)[:, None]
        truth_pos = global_positions(truth, offsets, ds.parents)
        interp = torch.as_tensor(train.interpolate_pose(past.numpy(), target.numpy(), n))
        e_interp = window_errors(interp, truth_pos, offsets, ds.parents)
        kinds = np.array([ds.kinds[c] for c in index[:, 0]])
        for c in (float(x) for x in a.scales.split(",")):
            torch.sigmoid = lambda x, c=c: torch.clamp(sigmoid(x) * c, max=1.0)  # the model's gate is torch.sigmoid
            try:
                with torch.no_grad():
                    e = window_errors(model(past, target, length=n), truth_pos, offsets, ds.parents)
            finally:
                torch.sigmoid = sigmoid
            ratios = {k: e[kinds == k].mean() / e_interp[kinds == k].mean() for k in sorted(set(kinds))}
            loc = np.isin(kinds, LOCOMOTION)
            print(f"{n:2d} frames, c {c:4.2f}: mean of per-kind ratios {np.mean(list(ratios.values())):.3f}, "
                  f"windows worse {np.mean(e > e_interp) * 100:4.1f}%, locomotion {e[loc].mean():.3f} cm, "
                  f"walk {e[kinds == 'walk'].mean():.2f} cm, wave-right-hand {ratios.get('wave-right-hand', np.nan):.3f}x")


if __name__ == "__main__":
    main()
