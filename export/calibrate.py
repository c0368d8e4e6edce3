"""``qtg calibrate CHECKPOINT --data CACHE --out GATED.pt``: fit the safety gate of a
trained QTG on held-out kinds of motion; see :mod:`qtg_export.calibration`. The top level
imports only the standard library (torch is imported when the command runs)."""


def add_calibrate_arguments(p):
    from .cli import non_negative_float, positive_int

    p.add_argument("checkpoint", help="a trained QTG checkpoint (.pt)")
    p.add_argument("--data", required=True, help="the dataset cache it was trained on (with held-out kinds)")
    p.add_argument("--out", required=True, help="the calibrated checkpoint to write (.pt; never the checkpoint or --data)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out (never an input)")
    p.add_argument("--hard", action="store_true", help="the hard novelty gate (99th percentile), for comparison")
    p.add_argument("--steps", type=positive_int, default=300, help="optimiser steps (default 300)")
    p.add_argument("--max-windows", dest="max_windows", type=positive_int, default=400, help="windows per split and length (default 400)")
    p.add_argument("--worse-weight", dest="worse_weight", type=non_negative_float, default=1.0,
                   help="weight of a window's excess over interpolation's error in the loss (default 1)")
    p.add_argument("--count-weight", dest="count_weight", type=non_negative_float, default=0.0,
                   help="weight of a smooth count of the windows worse than interpolation at all (default 0)")
    p.add_argument("--reversed-holdout", dest="reversed_holdout", action="store_true",
                   help="also calibrate on the held-out kinds' windows played backwards (motion no clip holds)")
    p.add_argument("--posture-holdout", dest="posture_holdout", action="store_true",
                   help="also calibrate on the held-out kinds' windows with posture offsets (poses no clip holds)")
    p.add_argument("--quiet", action="store_true")


def run_calibrate(a):
    from .paths import check_outputs

    check_outputs([("--out", a.out)], [("the checkpoint", a.checkpoint), ("--data", a.data)], a.force)
    from .calibration import calibrate

    cal = calibrate(a.checkpoint, a.data, a.out, hard=a.hard, steps=a.steps, max_windows=a.max_windows,
                    progress=not a.quiet, worse_weight=a.worse_weight, count_weight=a.count_weight,
                    reversed_holdout=a.reversed_holdout, posture_holdout=a.posture_holdout)
    print(f"wrote {a.out}: {cal['kind']} gate, weights {dict(zip(cal['features'], cal['weight']))}, bias {cal['bias']}")
    print(f"{'split/kind':34s} {'windows':>7s} {'interp':>7s} {'ungated':>8s} {'gated':>7s} {'gate':>5s} {'worse':>6s} {'ungated worse':>13s}")
    for name, r in cal["per_kind"].items():
        print(f"{name:34s} {r['windows']:7d} {r['interpolation']:7.2f} {r['ungated']:8.2f} {r['gated']:7.2f} "
              f"{r['gate']:5.2f} {r['worse']:6.1%} {r['ungated_worse']:13.1%}")
    return 0
