"""The figures a release's notes quote, read from the ``qtg evaluate`` files of one model.

    python tools/release_figures.py results/test
    python tools/release_figures.py results/test results/test-gate-ungated --holdout wave-right-hand

For each folder (its ``results.json``, results format 3) and each transition length it
prints what the model card, docs/history.md and the closing notes quote, so that nobody
copies them by hand out of results.md:

- the mean of the per-kind ratios to interpolation (each kind counts once) and the share of
  all windows worse than interpolation (in brackets: more than 10% worse);
- each kind named by ``--holdout`` (by default the held-out kinds the file records, those
  the data's split keeps out of train): its ratio and share, and the share of the other
  kinds' windows;
- per source (archive): the MPJPE in cm and its ratio to interpolation;
- the worst kind's ratio over the first three generated frames (the seam);
- where the file has them (``qtg`` with the foot clean-up, ``qtg_no_feet`` without, and
  the ground truth): foot skate as a multiple of the truth's, with and without the
  clean-up, and how much the clean-up moves the MPJPE.

Ratios to interpolation are those of ``vs_interpolation`` (the same windows, method by
method), as ``qtg evaluate`` wrote them; the format check is ``readme_tables``'s, beside
this file. The standard library only; paths are relative to the working directory.
"""

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from readme_tables import check_results  # noqa: E402  (the results format's one check)


def load(folder, method):
    """The results.json of ``folder``; ValueError naming the file when it is missing, not
    JSON, of another results version or without ``method`` against interpolation."""
    path = Path(folder) / "results.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file (give the folder qtg evaluate --out wrote)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a JSON file ({e})") from None
    check_results(path, doc)
    for length, block in doc["by_length"].items():
        compared = sorted(block.get("vs_interpolation", {}))
        if method not in compared:
            raise ValueError(f"{path}: length {length} has no {method!r} against interpolation "
                             f"(it has {', '.join(compared) or 'none'}; --method names another)")
    return path, doc


def share_without(per_kind, left_out):
    """The share of windows worse than interpolation over the kinds not in ``left_out``,
    weighted by each kind's windows; None when no kind is left."""
    kept = [k for name, k in per_kind.items() if name not in left_out]
    windows = sum(k["windows"] for k in kept)
    return None if windows == 0 else sum(k["windows_worse"] * k["windows"] for k in kept) / windows


def length_lines(length, block, holdout, method="qtg"):
    """The printed lines of one transition length of a results.json."""
    v = block["vs_interpolation"][method]
    per_kind = v["per_kind"]
    mean_kind = "–" if v["mean_kind_ratio"] is None else f"{v['mean_kind_ratio']:.3f}"
    lines = [f"{length} frames: mean of per-kind ratios {mean_kind}, "
             f"windows worse {100 * v['windows_worse']:.1f}% ({100 * v['windows_worse_10pct']:.1f}% by over 10%), "
             f"worst first-3 ratio {max(k['first3_ratio'] for k in per_kind.values()):.2f}"]
    for h in (h for h in holdout if h in per_kind):
        rest = share_without(per_kind, {h})
        lines.append(f"  {h} {per_kind[h]['ratio']:.2f}x, {100 * per_kind[h]['windows_worse']:.0f}% worse; the other kinds "
                     + ("none" if rest is None else f"{100 * rest:.1f}% worse"))
    for source, s in sorted(v.get("per_source", {}).items()):
        lines.append(f"  {source}: {s['mpjpe_cm']:.3f} cm, {s['ratio']:.3f}x")
    methods = block.get("methods", {})
    if method == "qtg" and all(m in methods for m in ("qtg", "qtg_no_feet", "ground_truth")):
        truth = methods["ground_truth"]["foot_skate_cm"]
        on, off = methods["qtg"], methods["qtg_no_feet"]
        lines.append(f"  foot skate {on['foot_skate_cm']:.3f} cm/frame, {on['foot_skate_cm'] / truth:.2f}x the truth's "
                     f"{truth:.3f} (without the clean-up {off['foot_skate_cm']:.3f}, {off['foot_skate_cm'] / truth:.2f}x); "
                     f"MPJPE {100 * (on['mpjpe_cm'] / off['mpjpe_cm'] - 1):+.1f}% by the clean-up")
    return lines


def report(folder, holdout=None, method="qtg"):
    """The printed lines of one results folder; ``holdout`` None: the held-out kinds the
    file records (files written before results.json recorded them: none, and a line says so)."""
    path, doc = load(folder, method)
    model = doc.get("model") or {}
    lines = [f"{path} (model sha256 {str(model.get('sha256', 'unknown'))[:8]}, split {doc.get('split')})"]
    if holdout is None:
        holdout = doc.get("holdout_kinds")
        if holdout is None:
            holdout = []
            lines.append("  (this file does not record its held-out kinds: name them with --holdout)")
    for length, block in doc["by_length"].items():
        lines += length_lines(length, block, holdout, method)
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", help="folders qtg evaluate --out wrote (each holds results.json)")
    parser.add_argument("--holdout", help="comma-separated kinds to report apart (default: the held-out kinds "
                                          "each results.json records)")
    parser.add_argument("--method", default="qtg",
                        help="the method to report (default qtg; `new` in a --checkpoint new=... evaluation)")
    args = parser.parse_args(argv)
    holdout = None if args.holdout is None else [h for h in args.holdout.split(",") if h]
    try:
        for i, folder in enumerate(args.folders):
            print(("\n" if i else "") + "\n".join(report(folder, holdout, args.method)))
        sys.stdout.flush()  # here, not at exit, so that a closed pipe is seen below
    except ValueError as e:
        print(f"release_figures: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout's reader has gone (`... | head`): stop quietly, as qtg does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return 0


if __name__ == "__main__":
    sys.exit(main())
