"""Experiment: one safety gate per body part instead of one per transition.

    .venv/bin/python benchmarks/part_gate.py runs/long/gated.pt --data cache/both.npz

The shipped gate (:mod:`qtg_runtime.form`, fitted by ``qtg calibrate``) scales the whole
correction of a transition by one weight. On the held-out ``wave-right-hand`` the model
invents motion on the arm that should stay still; a gate per body part could switch that arm
back to interpolation and keep the waving one. Here each part gets the gate's seven features
with the three rotation features (correction, context velocity, gap) taken over that part's
joints only, and every part shares the same eight numbers (no left/right or part-specific
parameters, so nothing is tied to one rig). Parts come from the skeleton alone: a new part
starts at every child of a joint with two or more children.

Fitted like ``qtg calibrate``'s soft gate (same windows, loss and optimiser, on the val and
holdout splits), then compared on the TEST split with the checkpoint's own gate and with no
gate: per kind, the ratio of mean MPJPE to interpolation's and the share of windows worse
than interpolation. Torch, no foot clean-up. A research script: nothing ships from it.

Run on two networks of 2026-12-16: the model before the shipped one (``runs/long/gated.pt``,
``benchmarks/results/2026-12-16-part-gate.txt``) and the shipped one (``runs/long2/gated.pt``,
``benchmarks/results/2026-12-16-part-gate-shipped.txt``). On neither did the per-part gate
separate the held-out wave: ``wave-right-hand`` 0.85-0.87x at 30 frames with either gate.
"""

import argparse

import numpy as np
import torch

from qtg_export import calibration, checkpoint, dataset
from qtg_runtime import form


def body_parts(parents):
    """``(J,)`` part index of every joint: part 0 holds the root, and a new part starts at
    each child of a joint with two or more children."""
    children = np.bincount([p for p in parents if p >= 0], minlength=len(parents))
    part = np.zeros(len(parents), int)
    count = 1
    for j in range(1, len(parents)):
        if children[parents[j]] >= 2:
            part[j], count = count, count + 1
        else:
            part[j] = part[parents[j]]
    return part


def channel_map(part):
    """``(D, P)`` 0/1 matrix: pose channel -> its part (the root translation is the root's part)."""
    J = len(part)
    of_channel = np.concatenate([[part[0]] * 3, np.repeat(part, 4)])
    m = np.zeros((3 + 4 * J, part.max() + 1), np.float32)
    m[np.arange(len(of_channel)), of_channel] = 1
    return torch.from_numpy(m)


def part_features(model, cases, part):
    """``(B, P, 7)``: the gate's features (:data:`qtg_runtime.form.GATE_FEATURES`), the
    rotation ones over each part's joints."""
    J, P = len(part), part.max() + 1
    joint_to_part = torch.zeros(J, P)
    joint_to_part[np.arange(J), part] = 1
    joint_to_part /= joint_to_part.sum(0)

    def log_rms(x):  # (B, T, 4 J) -> (B, P)
        mean_square = (x.reshape(x.shape[0], x.shape[1], J, 4) ** 2).mean(dim=(1, 3))
        return 0.5 * torch.log(mean_square @ joint_to_part + form.GATE_EPS)

    c = cases.context
    f = model.gate_features(c, cases.correction, cases.codes, cases.n)[:, None, :].repeat(1, P, 1)
    vel = torch.cat([c[:, 1:2] - c[:, :1], c[:, 3:] - c[:, 2:3]], dim=1)
    f[..., 0] = log_rms(cases.correction[..., 3:])
    f[..., 2] = log_rms(vel[..., 3:])
    f[..., 4] = log_rms((c[:, 2:3] - c[:, 1:2])[..., 3:])
    return f.detach()


def fit(model, sets, parents, part, steps):
    """The shared weight ``(7,)`` and bias of the per-part gate, fitted like ``qtg calibrate``."""
    channels = channel_map(part)
    feats = [part_features(model, c, part) for c in sets]
    weight, bias, history = calibration.fit_gate(model, sets, feats, parents, steps,
                                                 gate=lambda f, w, b: torch.sigmoid(f @ w + b) @ channels.T)  # (B, D)
    for step, loss in history:
        print(f"step {step}: loss {loss:.4f}", flush=True)
    return weight, bias


def compare(model, ds, parents, part, weight, bias, lengths, rng):
    """Print, per length and gate, the per-kind ratios to interpolation and windows worse."""
    channels = channel_map(part)
    for n in lengths:
        cases = calibration.Cases(model, ds, "test", n, 10, 10 ** 9, rng)
        with torch.no_grad():
            one = torch.sigmoid(model.gate_features(cases.context, cases.correction, cases.codes, n)
                                @ model.gate_weight + model.gate_bias)
            per_part = torch.sigmoid(part_features(model, cases, part) @ weight + bias) @ channels.T
            gates = {"none": None, "one per transition": one, "one per part": per_part}
            for name, g in gates.items():
                e = calibration.gated_error(model, cases, parents, g).numpy()
                interp = cases.interp.numpy()
                kinds = np.unique(cases.kinds)
                ratio = {k: e[cases.kinds == k].mean() / interp[cases.kinds == k].mean() for k in kinds}
                worse = {k: (e[cases.kinds == k] > interp[cases.kinds == k]).mean() for k in kinds}
                print(f"{n:3d} frames, gate {name:19s} mean of per-kind ratios {np.mean(list(ratio.values())):.3f}, "
                      f"windows worse {(e > interp).mean():.1%}")
                print("     " + ", ".join(f"{k} {ratio[k]:.2f}x {worse[k]:.0%}" for k in kinds), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", help="a calibrated QTG checkpoint (qtg calibrate): its gate and code statistics")
    ap.add_argument("--data", required=True, help="dataset cache (qtg prepare) with val, holdout and test splits")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--lengths", default="10,30,60")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    ckpt = checkpoint.load(a.checkpoint, kind="qtg")
    model = checkpoint.build_model(ckpt, a.checkpoint)
    ds = dataset.load(a.data)
    parents = [int(p) for p in ds.parents]
    part = body_parts(parents)
    for p in range(part.max() + 1):
        print(f"part {p}: {', '.join(ds.joint_names[j] for j in np.flatnonzero(part == p))}")
    sets = [calibration.Cases(model, ds, split, n, 10, 400, rng) for split in ("holdout", "val")
            for n in calibration.LENGTHS if len(ds.window_index(split, 10, n))]
    weight, bias = fit(model, sets, parents, part, a.steps)
    print("per-part gate: weight", np.round(weight.numpy(), 3).tolist(), "bias", round(float(bias[0]), 3))
    compare(model, ds, parents, part, weight, bias, [int(x) for x in a.lengths.split(",")], rng)


if __name__ == "__main__":
    main()
