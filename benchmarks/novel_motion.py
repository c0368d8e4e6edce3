"""Experiment: models on motion no clip holds, made from a split's windows.

    .venv/bin/python benchmarks/novel_motion.py MODEL [MODEL ...] --data cache/both.npz [--split val]

The archives hold walks, runs, turns and standing gestures of one capture; a game also
has crouched walks, kicks, a body that faces away from where it goes. Each probe here
changes every window of the split the same way over all its frames (context and truth
alike), so the truth is still one continuous motion: a constant posture offset
(``hunched``: spine and chest bent 25 degrees; ``crouched``: thighs 40, shins -60;
``sideways``: the body turned 90 degrees from its path) or a movement added on top of the
clip's (``arms swinging``, ``leg kicking``, ``torso twisting``: a sine on one rotation,
random phase per window). Offsets act in the joint's own frame (``rot * q``,
:func:`qtg_export.augment.posture`), the sideways turn in the world's. The probes name
joints of the Bandai Namco rig (``Spine``, ``UpperLeg_L``, ...).

Per probe and length: interpolation's MPJPE (cm) over the transition frames, each
model's ratio to it, the share of windows where the model is worse, and the mean gate
(1 for a model without one). Torch, the models as given (a calibrated checkpoint's gate
included; a ``.npz`` weight file as exported), no foot clean-up. A research script:
nothing ships from it.
"""

import numpy as np
import torch

from qtg_export import train
from qtg_runtime import quat, skeleton, space

from transformed_windows import parse

# name: (joints, axis in the joint's frame, degrees, hertz (0: constant)); several parts add up.
PROBES = {
    "none": [],
    "hunched": [(("Spine", "Chest"), (1, 0, 0), 25, 0)],
    "crouched": [(("UpperLeg_L", "UpperLeg_R"), (1, 0, 0), 40, 0), (("LowerLeg_L", "LowerLeg_R"), (1, 0, 0), -60, 0)],
    "sideways": [(("Hips",), "up", 90, 0)],
    "arms swinging": [(("UpperArm_L", "UpperArm_R"), (0, 0, 1), 50, 1.5)],
    "leg kicking": [(("UpperLeg_R",), (1, 0, 0), 45, 1.0)],
    "torso twisting": [(("Spine",), (0, 1, 0), 30, 0.7)],
}


def apply(rot, names, parts, fps, rng):
    """``rot (N, L, J, 4)`` with a probe's ``parts`` applied: a new array."""
    N, L = rot.shape[:2]
    rot = rot.copy()
    for joints, axis, degrees, hz in parts:
        phase = rng.uniform(0, 2 * np.pi, size=(N, 1))
        wave = np.sin(2 * np.pi * hz * np.arange(L) / fps + phase) if hz else np.ones((N, L))
        if axis == "up":  # the root turned in the world's frame
            q = quat.from_angle_axis(np.deg2rad(degrees) * wave, skeleton.UP)
        else:
            q = quat.from_angle_axis(np.deg2rad(degrees) * wave, np.asarray(axis, float))
        for j in (joint_index(names, name) for name in joints):
            rot[:, :, j] = quat.mul(q, rot[:, :, j]) if axis == "up" else quat.mul(rot[:, :, j], q)
    return rot


def joint_index(names, name):
    """The index of a probe's joint in ``names``; a ``ValueError`` when the rig has none of that name."""
    if name not in names:
        raise ValueError(f"the probes name joints of the Bandai Namco rig; this cache has no {name!r}")
    return names.index(name)


def _check_joints(ds):
    for parts in PROBES.values():
        for joints, *_ in parts:
            for name in joints:
                joint_index(ds.joint_names, name)


def main(argv=None):
    a, ds, models, lengths = parse(argv, __doc__.split("\n")[0], 600, "probe (at most)", check=_check_joints)
    torch.set_num_threads(1)
    parents = [int(j) for j in ds.parents]
    print(f"{a.split} split of {a.data}, at most {a.windows} windows per row (seed {a.seed}); torch, no foot clean-up")
    print("| probe | frames | interpolation cm | " + " | ".join(f"{m}: ratio · worse · gate" for m in a.models) + " |")
    print("|---|---:|---:|" + "---:|" * len(models))
    for name, parts in PROBES.items():
        for n in lengths:
            rng = np.random.default_rng(a.seed)
            index = ds.window_index(a.split, 10, n)
            index = index[np.sort(rng.choice(len(index), size=min(a.windows, len(index)), replace=False))]
            pos, rot = ds.world_windows(index, n)
            pos, rot, _, _ = space.relativise(pos, apply(rot, ds.joint_names, parts, ds.fps, rng))
            w = space.pack(pos, rot).astype(np.float32)
            off = ds.clip_offsets[index[:, 0]]
            past, truth, target = train.split_context(w.astype(np.float64))
            interp = train.joint_errors(train.interpolate_pose(past, target, n), truth, off, parents)
            cells = []
            for m in models:
                err = train.mpjpe_windows(m, w, off, parents, n)
                with torch.no_grad():
                    context = torch.as_tensor(w)
                    _, gate = m(context[:, :space.PAST], context[:, -space.TARGET:], length=n, return_confidence=True)
                cells.append(f"{err.mean() / interp.mean():.2f}× · {100 * np.mean(err > interp):.0f}% · {float(gate.mean()):.2f}")
            print(f"| {name} | {n} | {interp.mean():.2f} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
