"""Experiment: models on the test split's windows mirrored, played backwards and retimed.

    .venv/bin/python benchmarks/transformed_windows.py MODEL [MODEL ...] --data cache/both.npz [--split val]

A mirrored walk is a walk, and a clip played backwards is motion a game makes (walking
backwards); neither is in the test split as it is. Here windows are drawn from the test
split's clips the way training draws them (``qtg_export.train.Sampler``, the same seed for
every model) and transformed by one augmentation at a time, always on: ``none``, ``mirror``
(clips whose mirror image is a held-out kind are left out, as in training), ``reverse``,
``tempo 0.8`` and ``tempo 1.25`` (played 0.8x and 1.25x as fast). Per transformation and
length: the model's MPJPE (cm) over the transition frames, interpolation's, their ratio and
the share of windows where the model is worse. Torch, the models as given (a calibrated
checkpoint's gate included; a ``.npz`` weight file as exported, gate included), no foot
clean-up. A research script: nothing ships from it.

Run on the network shipped on 2026-12-16 before mirroring was fixed (and its fine-tune with
augmentation): ``benchmarks/results/2026-12-16-transformed-windows.txt``.
"""

import argparse
import os

import numpy as np
import torch

from qtg_export import checkpoint, dataset, train

TRANSFORMS = {  # name: the training sampler's augmentation settings
    "none": dict(augment="none"),
    "mirror": dict(augment="mirror", p_mirror=1.0),
    "reverse": dict(augment="reverse", p_reverse=1.0),
    "tempo 0.8": dict(augment="tempo", p_tempo=1.0, tempo="0.8-0.8"),
    "tempo 1.25": dict(augment="tempo", p_tempo=1.0, tempo="1.25-1.25"),
}


def load(path):
    """The torch model of a checkpoint or of a weight file (gate included)."""
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    if path.endswith(".npz"):
        return checkpoint.build_model(checkpoint.from_weight_file(path, gate=True), path)
    return checkpoint.load_model(path, kind="qtg")


def windows(ds, split, transform, n, count, seed):
    """``count`` windows of ``n`` frames of ``split``'s clips, transformed: (windows, offsets)."""
    sampler = train.Sampler(ds, split, dict(train.default_args(), **TRANSFORMS[transform]))
    rng = np.random.default_rng(seed)
    parts = [sampler.sample(rng, n, min(256, count - i)) for i in range(0, count, 256)]
    return np.concatenate([w for w, _ in parts]), np.concatenate([o for _, o in parts])


def parse(argv, description, windows, what, check=None):
    """The command line both experiments take (models, cache, lengths, windows, split,
    seed): ``(args, dataset, models, lengths)``; a bad argument or file is a one-line
    error (``check(ds)`` may raise one more ``ValueError``)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("models", nargs="+", help="calibrated checkpoints (.pt) or weight files (.npz)")
    p.add_argument("--data", required=True, help="the prepared cache (.npz)")
    p.add_argument("--lengths", default="10,30,60", help="transition lengths (default 10,30,60)")
    p.add_argument("--windows", type=int, default=windows, help=f"windows per {what} and length (default {windows})")
    p.add_argument("--split", default="test", help="the split whose clips are drawn (default test; val to choose by)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    try:  # the loaders' messages name the file and what is wrong
        ds = dataset.load(a.data)
        if not len(ds.clips(a.split)):
            raise ValueError(f"{a.data}: no clips in split {a.split!r}")
        models = [load(m) for m in a.models]
        lengths = [int(x) for x in a.lengths.split(",")]
        if check is not None:
            check(ds)
    except (OSError, ValueError) as e:
        p.error(str(e))
    return a, ds, models, lengths


def main(argv=None):
    a, ds, models, lengths = parse(argv, __doc__.split("\n")[0], 1024, "transformation")
    torch.set_num_threads(1)
    parents = [int(j) for j in ds.parents]
    print(f"{a.split} split of {a.data}, {a.windows} windows per row (seed {a.seed}); torch, no foot clean-up")
    print("| transformation | frames | interpolation cm | " + " | ".join(f"{m}: cm · ratio · worse" for m in a.models) + " |")
    print("|---|---:|---:|" + "---:|" * len(models))
    for transform in TRANSFORMS:
        for n in lengths:
            w, off = windows(ds, a.split, transform, n, a.windows, a.seed)
            past, truth, target = train.split_context(w.astype(np.float64))
            interp = train.joint_errors(train.interpolate_pose(past, target, n), truth, off, parents)
            cells = []
            for m in models:
                err = train.mpjpe_windows(m, w, off, parents, n)
                cells.append(f"{err.mean():.2f} · {err.mean() / interp.mean():.2f}× · {100 * np.mean(err > interp):.0f}%")
            print(f"| {transform} | {n} | {interp.mean():.2f} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
