"""Foot skate and MPJPE of the shipped model's transitions before and after
:func:`qtg_runtime.feet.plant`, against the ground truth, and the time of ``plant``.

    .venv/bin/python benchmarks/feet_plant.py /tmp/data/loco/bandai-namco-2-locomotion --every 10
    .venv/bin/python benchmarks/feet_plant.py qtg_runtime/data/sample --every 1 --reference

Windows of 2 + 30 + 2 frames every ``--stride`` frames of every ``--every``-th clip
(``.bvh`` or ``.bvh.gz``, 30 fps). Foot skate as ``qtg evaluate`` measures it
(metrics.foot_skate_cm over the last past frame and the transition, floors from the
ground truth); MPJPE over the transition's frames. Then the time of one ``plant`` call
at each ``--batch`` size (median and min over ``--repeat`` rounds, of the thread's CPU
time and of the wall clock; the rig prepared once, as the model does); ``--reference``
also times the previous implementation (tests/feet_reference.py). ``--chunk-frames
1024 0`` times ``plant`` at each of those ``feet.CHUNK_FRAMES`` (0: the whole batch in
one pass) in turns, round by round, so that a noisy machine slows them alike:

    .venv/bin/python benchmarks/feet_plant.py qtg_runtime/data/sample --every 1 --length 60 --batch 64 256 1024 --chunk-frames 1024 0
"""

import argparse
import importlib.util
import inspect
import sys
import time
import timeit
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

import qtg_runtime
from qtg_runtime import bvh, feet, metrics, quat, skeleton


def clip_arrays(clip, names):
    idx = [clip.index(n) for n in names]
    g_rot, g_pos = skeleton.forward_kinematics(clip.rotations, clip.positions, clip.parents)
    rot = clip.rotations[:, idx].copy()
    rot[:, 0] = g_rot[:, idx[0]]
    return g_pos[:, idx[0]], quat.unroll(rot, axis=0)


def windows(paths, names, T, stride):
    R, Q = [], []
    for path in paths:
        clip = bvh.load(path)
        if abs(1.0 / clip.frame_time - 30.0) > 0.01:
            sys.exit(f"{path}: {1.0 / clip.frame_time:.2f} fps, this script expects 30")
        root, rot = clip_arrays(clip, names)
        for s in range(0, len(root) - T - 4 + 1, stride):
            R.append(root[s:s + T + 4])
            Q.append(rot[s:s + T + 4])
    return np.array(R), np.array(Q)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", type=Path, help="folder of .bvh or .bvh.gz clips")
    ap.add_argument("--every", type=int, default=10, help="take every N-th clip (default 10)")
    ap.add_argument("--stride", type=int, default=15, help="frames between windows (default 15)")
    ap.add_argument("--pin", choices=("mean", "start"), default="mean")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 64], help="batch sizes to time (default 1 64)")
    ap.add_argument("--repeat", type=int, default=31, help="timing rounds (default 31)")
    ap.add_argument("--reference", action="store_true", help="also time the previous plant (tests/feet_reference.py)")
    ap.add_argument("--length", type=int, default=None, help="transition length (default: the model's)")
    ap.add_argument("--chunk-frames", type=int, nargs="+", default=None,
                    help="time plant at each of these feet.CHUNK_FRAMES in turns (0: one pass)")
    args = ap.parse_args(argv)
    if min(args.batch) < 1 or args.repeat < 1:
        ap.error(f"--batch and --repeat: expected numbers >= 1, got {args.batch} and {args.repeat}")
    if args.chunk_frames is not None and min(args.chunk_frames) < 0:
        ap.error(f"--chunk-frames: expected numbers >= 0, got {args.chunk_frames}")
    if args.length is not None and not 1 <= args.length <= 600:
        ap.error(f"--length: expected 1 to 600 frames, got {args.length}")
    model = qtg_runtime.load_model()
    legs = feet.find_feet(model.joint_names, model.parents)
    paths = sorted(list(args.source.glob("*.bvh")) + list(args.source.glob("*.bvh.gz")))[::args.every]
    if not paths:
        sys.exit(f"{args.source}: no .bvh or .bvh.gz clips")
    T = args.length or model.transition_length
    R, Q = windows(paths, model.joint_names, T, args.stride)
    if not len(R):
        sys.exit(f"{args.source}: no clip is longer than {T + 4} frames")
    past, target = (R[:, :2], Q[:, :2]), (R[:, -2:], Q[:, -2:])
    # The model's own transitions: without the clean-up where generate_transition has it.
    off = {"plant_feet": False} if "plant_feet" in inspect.signature(model.generate_transition).parameters else {}
    if args.length is not None:
        off["length"] = T
    root, rot = model.generate_transition(*past, *target, **off)
    new_root, new_rot = feet.plant(root, rot, model.offsets, model.parents, legs, context=past + target,
                                   pin=args.pin)

    found = metrics.feet_in_windows(R, Q, {"model": (root, rot), "model+plant": (new_root, new_rot)},
                                    model.offsets, model.parents, legs.foot_joints())
    print(f"{len(paths)} clips, {len(R)} windows, pin={args.pin}")
    for name, m in found.items():
        seams = metrics.seam_jumps(m["positions"])
        print(f"{name:12s} skate {m['skate_cm']:.3f} cm/frame ({m['skate_ratio']:.2f}x truth, {m['skate_fraction']:.1%} "
              f"of contact steps > 1 cm)  MPJPE {m['mpjpe_cm']:.3f} cm  seam velocity jump start/end "
              f"{seams['velocity_start'].mean():.3f}/{seams['velocity_end'].mean():.3f} cm")
    rig = feet.prepare(model.offsets, model.parents, legs)
    if args.chunk_frames is not None:
        return time_chunks(model, rig, root, rot, past + target, args)
    timed = [("plant", feet.plant, rig)]
    if args.reference:
        path = Path(__file__).resolve().parent.parent / "tests" / "feet_reference.py"
        spec = importlib.util.spec_from_file_location("feet_reference", path)
        reference = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(reference)
        timed.append(("previous plant", reference.plant, legs))
    for batch in args.batch:
        pick = np.arange(batch) % len(R)
        frames = (root[pick], rot[pick]) if batch > 1 else (root[0], rot[0])
        ctx = tuple(a[pick] if batch > 1 else a[0] for a in past + target)
        for name, fn, what in timed:
            call = lambda: fn(*frames, model.offsets, model.parents, what, context=ctx, pin=args.pin)  # noqa: E731
            n = max(1, int(0.05 / max(min(timeit.repeat(call, number=1, repeat=3)), 1e-6)))
            cpu = np.array(timeit.Timer(call, timer=time.thread_time).repeat(number=n, repeat=args.repeat)) / n
            wall = np.array(timeit.repeat(call, number=n, repeat=args.repeat)) / n
            print(f"{name}, batch {batch}, {T} frames: CPU median {np.median(cpu) * 1e6:.0f} us, "
                  f"min {cpu.min() * 1e6:.0f} us; wall median {np.median(wall) * 1e6:.0f} us, "
                  f"min {wall.min() * 1e6:.0f} us ({args.repeat} x {n} calls)")


def time_chunks(model, rig, root, rot, context, args):
    """plant's CPU time per transition at each --chunk-frames, in turns round by round."""
    settings, default = args.chunk_frames, feet.CHUNK_FRAMES
    T = root.shape[-2]
    print(f"plant, {T} frames, one thread, CPU time per transition (median and min over {args.repeat} rounds); "
          f"feet.CHUNK_FRAMES is {default}")
    with threadpool_limits(1):
        for batch in args.batch:
            pick = np.arange(batch) % len(root)
            frames, ctx = (root[pick], rot[pick]), tuple(a[pick] for a in context)
            times = {c: [] for c in settings}
            try:
                for _ in range(args.repeat):
                    for c in settings:
                        feet.CHUNK_FRAMES = c or 2 ** 62
                        start = time.thread_time()
                        feet.plant(*frames, model.offsets, model.parents, rig, context=ctx, pin=args.pin)
                        times[c].append((time.thread_time() - start) / batch)
            finally:
                feet.CHUNK_FRAMES = default
            print(f"batch {batch:5d}: " + "  ".join(
                f"{'one pass' if c == 0 else f'chunks of {c}'}: {np.median(v) * 1e6:6.1f} / {min(v) * 1e6:6.1f} us"
                for c, v in times.items()))


if __name__ == "__main__":
    main()
