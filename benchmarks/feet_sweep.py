"""The foot clean-up's contact speed threshold: foot skate and MPJPE of the shipped model's
transitions on the VAL split of a dataset cache (never the test split), at several lengths,
without the clean-up and with it at each threshold.

    .venv/bin/python benchmarks/feet_sweep.py --data cache/both.npz --lengths 10,30,60 --speeds 2,4,5,6

Windows of 2 + N + 2 frames every 10 frames of the val clips (at most ``--windows`` of them,
drawn with a fixed seed). Foot skate as ``qtg evaluate`` measures it
(:func:`qtg_runtime.metrics.foot_skate_cm` over the last past frame and the transition, floors
from the ground truth), on the model's skeleton; MPJPE over the transition's frames.
"""

import argparse

import numpy as np
from threadpoolctl import threadpool_limits

import qtg_runtime
from qtg_export import dataset
from qtg_runtime import feet, metrics, quat


def sweep(model, ds, length, speeds, windows, seed=0):
    """``[(label, skate cm/frame, skate / truth's, MPJPE cm)]``: the truth, no clean-up, each speed,
    and the runtime's default at this length (:func:`qtg_runtime.feet.contact_speed`)."""
    index = ds.window_index("val", 10, length)
    rng = np.random.default_rng(seed)
    index = index[np.sort(rng.choice(len(index), size=min(windows, len(index)), replace=False))]
    R, Q = ds.world_windows(index, length=length)
    past, target = (R[:, :2], Q[:, :2]), (R[:, -2:], Q[:, -2:])
    root, rot = model.generate_transition(*past, *target, length=length, plant_feet=False)

    context = (past[0], quat.normalize(past[1]), target[0], quat.normalize(target[1]))
    candidates = {"no clean-up": (root, rot)}
    for s in speeds:
        candidates[f"speed {s:g} cm/frame"] = feet.plant(root, rot, model.offsets, model.parents, model.feet,
                                                         context=context, speed_cm=s)
    candidates[f"default: {feet.contact_speed(length):g} cm/frame"] = feet.plant(
        root, rot, model.offsets, model.parents, model.feet, context=context)
    found = metrics.feet_in_windows(R, Q, candidates, model.offsets, model.parents, model.feet.feet.foot_joints())
    rows = [(name, m["skate_cm"], m["skate_ratio"], m["mpjpe_cm"]) for name, m in found.items()]
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset cache (qtg prepare) of the model's skeleton")
    ap.add_argument("--model", help="NumPy model file (default: the shipped model)")
    ap.add_argument("--lengths", default="10,30,60")
    ap.add_argument("--speeds", default="2,4,5,6", help="contact speed thresholds to try, cm per frame")
    ap.add_argument("--windows", type=int, default=1500, help="val windows per length (default 1500)")
    a = ap.parse_args(argv)
    threadpool_limits(1)
    model = qtg_runtime.load_model(a.model)
    ds = dataset.load(a.data)
    speeds = [float(s) for s in a.speeds.split(",")]
    print(f"model {model.path} (sha256 {model.sha256[:16]}...), val split of {a.data}; default speeds by length {feet.SPEED_BY_LENGTH}")
    for n in (int(x) for x in a.lengths.split(",")):
        rows = sweep(model, ds, n, speeds, a.windows)
        base = rows[1][3]
        print(f"\n{n} frames: | clean-up | skate cm/frame | × truth | MPJPE cm | MPJPE vs none |")
        print(f"| truth | {rows[0][1]:.3f} | 1.00 | – | – |")
        for label, skate, ratio, mpjpe in rows[1:]:
            print(f"| {label} | {skate:.3f} | {ratio:.2f} | {mpjpe:.3f} | {(mpjpe / base - 1) * 100:+.1f}% |")


if __name__ == "__main__":
    main()
