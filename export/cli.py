"""The ``qtg`` command line.

Each subcommand imports what it needs inside its handler, so commands that only
use the NumPy runtime (``generate``, ``evaluate``) start without importing torch.

Subcommands other than ``prepare`` and ``train`` live in the module named in
``COMMANDS``: it provides ``add_arguments(parser)`` and ``run(args)``, and its
top level imports only numpy, the standard library and ``qtg_runtime`` (torch,
onnx and matplotlib are imported inside functions), so building the parser
stays fast.
"""

import argparse
import importlib
import math
import os
import select
import sys

# (name, module under qtg_export, help)
COMMANDS = [
    ("calibrate", "calibrate", "fit the safety gate of a trained QTG on held-out kinds of motion"),
    ("export", "exporter", "export a checkpoint to ONNX and to the NumPy weight file"),
    ("check", "exporter", "compare an exported .npz and .onnx pair (and the torch checkpoint)"),
    ("ops", "ops", "count multiply-accumulates per transition of QTG and RTN"),
    ("evaluate", "evaluate", "evaluate QTG and the classical baselines on held-out windows"),
    ("bench", "bench", "time every engine side by side"),
    ("generate", "generate", "generate a transition between two BVH clips"),
    ("demo", "demo", "run the offline demo on the shipped sample and model"),
]


# What a user gets wrong (a file, a folder, a value): one line on stderr, exit code 2.
# Any other exception is a bug of ours and keeps its traceback.
USER_ERRORS = (ValueError, KeyError, FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError,
               FileExistsError)


# ----------------------------------------------------------------------------- option types
# For ``type=`` of argparse options: a bad value is "argument --batch: expected a positive
# whole number, got '0'", exit code 2, before any work starts.

def _number(text, kind, check, what):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(value) and check(value)):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def positive_int(text):
    """A whole number >= 1."""
    return _number(text, int, lambda v: v >= 1, "a positive whole number")


def non_negative_int(text):
    """A whole number >= 0."""
    return _number(text, int, lambda v: v >= 0, "a whole number >= 0")


def positive_float(text):
    """A finite number > 0."""
    return _number(text, float, lambda v: v > 0, "a positive number")


def non_negative_float(text):
    """A finite number >= 0."""
    return _number(text, float, lambda v: v >= 0, "a number >= 0")


def probability(text):
    """A number from 0 to 1."""
    return _number(text, float, lambda v: 0 <= v <= 1, "a number from 0 to 1")


def unit_interval_open(text):
    """A number from 0 up to (not including) 1, as Adam's betas."""
    return _number(text, float, lambda v: 0 <= v < 1, "a number from 0 up to 1 (not 1)")


def add_units_arguments(p, what="the clips"):
    """``--units NAME`` | ``--scale FACTOR``: the length unit of ``what`` (the model works
    in cm); read back with :func:`units_scale`."""
    from qtg_runtime.rig import UNITS

    g = p.add_mutually_exclusive_group()
    g.add_argument("--units", choices=sorted(UNITS, key=UNITS.get),
                   help=f"the length unit of {what}' positions and offsets (default cm); they are converted to cm")
    g.add_argument("--scale", type=positive_float, metavar="FACTOR",
                   help=f"multiply the lengths of {what} by FACTOR to get cm (instead of --units)")


def units_scale(a):
    """The factor to cm of ``--units`` / ``--scale`` (1.0 when neither is given)."""
    from qtg_runtime.rig import UNITS

    if getattr(a, "scale", None) is not None:
        return float(a.scale)
    return UNITS[getattr(a, "units", None) or "cm"]


class Parser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr (exit code 2) that names the option
    and points to ``--help``, instead of the usage block and the error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def cmd_prepare(a):
    from . import dataset, paths

    paths.check_outputs([("--out", a.out)], [("--data", d) for d in a.data], a.force)
    paths.check_suffix(a.out, (".npz",), "--out")
    config = dataset.Config(transition=a.transition, kind_pattern=a.kind_pattern,
                            holdout_kinds=tuple(k for k in a.holdout_kinds.split(",") if k), scale=units_scale(a))
    if a.joints:
        config.joints = a.joints.split(",")
    summary = dataset.prepare(a.data, a.out, config, progress=not a.quiet, license=a.license, attribution=a.attribution)
    print(f"wrote {summary['out']}")
    print(f"{'split':8s} {'clips':>6s} {'frames':>8s} {'windows (stride 10)':>20s}")
    for split in dataset.SPLITS:
        s = summary[split]
        print(f"{split:8s} {s['clips']:6d} {s['frames']:8d} {s['windows']:20d}")
    print(f"\n{'kind':24s} {'source':28s} " + " ".join(f"{sp:>13s}" for sp in dataset.SPLITS) + f" {'too short':>9s}")
    for kind, row in summary["kinds"].items():
        cells = " ".join(f"{row[sp]['clips']:5d} ({row[sp]['windows']:5d})" for sp in dataset.SPLITS)
        print(f"{kind:24s} {','.join(row['source']):28s} {cells} {row['too_short']:9d}")
    print("(clips (windows at stride 10); 'too short': clips shorter than one 2 + T + 2 window, kept but unused at T)")
    print(f"{summary['joints']} model joints; clips loaded in {summary['load_seconds']:.1f} s, "
          f"{summary['seconds']:.1f} s in all")
    print(f"licence: {summary['license'].splitlines()[0]}")
    unit = f" ({a.units})" if a.units else ""
    print(f"lengths x {summary['scale']:g}{unit} to cm: median bone {summary['bone_cm']:.3g} cm")
    if summary["bone_cm"] and not 1.0 <= summary["bone_cm"] <= 100.0:
        hint = "metres (--units m)" if summary["bone_cm"] < 1.0 else "millimetres (--units mm)"
        print(f"warning: the median bone is {summary['bone_cm']:.3g} cm long after scaling by {summary['scale']:g}: "
              f"are the clips in {hint}?", file=sys.stderr)
    unknown = [k for k in ("license", "attribution") if summary[k] == dataset.UNSPECIFIED]
    if unknown:
        print(f"warning: no {' or '.join(unknown)} given or found beside the data (a LICENSE / ATTRIBUTION file): "
              f"pass {' and '.join('--' + k for k in unknown)}; every model trained on this cache carries them",
              file=sys.stderr)
    for split in summary["empty_splits"]:
        print(f"warning: split {split!r} has no windows", file=sys.stderr)
    for kind in summary["holdout_kinds_missing"]:
        print(f"warning: held-out kind {kind!r} is not in the data (see --holdout-kinds)", file=sys.stderr)
    if summary["too_short"]:
        print(f"warning: {summary['too_short']} clips are shorter than one window of {config.transition} + 4 frames",
              file=sys.stderr)


def cmd_train(a):
    import os

    from . import distributed, train

    opts = {k: getattr(a, k) for k in train.default_args() if hasattr(a, k) and getattr(a, k) is not None}
    opts["progress"] = not a.quiet
    nproc = a.nproc or 1
    if nproc < 1:
        raise ValueError(f"--nproc: expected a positive whole number, got {nproc}")
    if nproc > 1 and "WORLD_SIZE" in os.environ:
        raise ValueError(f"--nproc {nproc}: this process was started by torchrun (WORLD_SIZE={os.environ['WORLD_SIZE']}); "
                         "leave --nproc out and give torchrun --nproc-per-node instead")
    if nproc > 1:
        train.check_run(a.data, a.out, resume=a.resume, force=a.force, processes=nproc, **opts)  # before N workers start
        distributed.launch(nproc, train.train, a.data, a.out, resume=a.resume, force=a.force, **opts)
        best = os.path.join(a.out, "best.pt")
    else:
        best = train.train(a.data, a.out, resume=a.resume, force=a.force, **opts)
    if distributed.from_environment().main:
        print(f"best checkpoint: {best}")


def add_train_arguments(s):
    """The options of ``qtg train`` (also those of ``python -m qtg_export.train_entry``)."""
    s.add_argument("--data", required=True, help="dataset cache from `qtg prepare`")
    s.add_argument("--model", choices=["qtg", "rtn"], default="qtg")
    s.add_argument("--out", required=True, help="run folder (checkpoints last.pt, best.pt and log.jsonl)")
    s.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    s.add_argument("--epochs", type=positive_int)
    s.add_argument("--batch", type=positive_int)
    s.add_argument("--lr", type=positive_float)
    s.add_argument("--beta1", type=unit_interval_open)
    s.add_argument("--beta2", type=unit_interval_open)
    s.add_argument("--weight-decay", dest="weight_decay", type=non_negative_float)
    s.add_argument("--lr-decay-epochs", dest="lr_decay_epochs", type=positive_int, help="cosine decay of the lr to 0 over this many epochs")
    s.add_argument("--stride", type=positive_int, help="window stride of the training clips (default 5)")
    s.add_argument("--seed", type=int)
    s.add_argument("--w-pose", dest="w_pose", type=non_negative_float, help="weight of the pose-vector MAE (paper loss)")
    s.add_argument("--w-pos", dest="w_pos", type=non_negative_float, help="weight of the global position term (m)")
    s.add_argument("--w-vel", dest="w_vel", type=non_negative_float, help="weight of the global velocity (seam) term")
    s.add_argument("--w-recon", dest="w_recon", type=non_negative_float, help="weight of the auto-encoder term (paper form)")
    s.add_argument("--w-safe", dest="w_safe", type=non_negative_float,
                   help="weight of the hinge on windows not clearly better than interpolation (default 0: off)")
    s.add_argument("--safe-margin", dest="safe_margin", type=unit_interval_open,
                   help="the hinge acts on windows above (1 - margin) x interpolation's error (default 0.1)")
    s.add_argument("--init", help="fine-tune: start from this checkpoint's (or weight file's, .npz) weights and settings "
                                  "(a new run in OUT)")
    s.add_argument("--latent", type=positive_int)
    s.add_argument("--hidden", type=positive_int,
                   help="hidden units of the encoder and decoder; with --init, a larger value widens the model first")
    s.add_argument("--gru", type=positive_int)
    s.add_argument("--base", choices=["hermite", "lerp", "none"], help="blend the QTG corrects ('none': the paper's form)")
    s.add_argument("--window", choices=["none", "sine"], help="seam window on the QTG correction (default sine, as shipped)")
    s.add_argument("--threads", type=positive_int, help="torch threads (default 1)")
    s.add_argument("--max-minutes", dest="max_minutes", type=positive_float, help="stop (with a checkpoint) after this long")
    s.add_argument("--max-steps", dest="max_steps", type=positive_int, help="stop (with a checkpoint) after this many steps in all")
    s.add_argument("--lengths", help="transition lengths drawn per step, A-B frames (default 5-60)")
    s.add_argument("--time-scale", dest="time_scale", type=positive_int, help="frames that make 1.0 of the time-to-arrival input (default 30)")
    s.add_argument("--length-power", dest="length_power", type=non_negative_float,
                   help="weigh each step's loss by (time scale / N)^P, N its length (default 0: alike)")
    s.add_argument("--augment", help="comma-separated: mirror, reverse, tempo, splice, posture, freeze, or none "
                                     "(default mirror,reverse,tempo)")
    s.add_argument("--p-mirror", dest="p_mirror", type=probability, help="share of windows mirrored (default 0.5)")
    s.add_argument("--p-reverse", dest="p_reverse", type=probability, help="share of windows played backwards (default 0.25)")
    s.add_argument("--p-tempo", dest="p_tempo", type=probability, help="share of batches at another tempo (default 0.5)")
    s.add_argument("--tempo", help="tempo range A-B (default 0.8-1.25)")
    s.add_argument("--p-splice", dest="p_splice", type=probability,
                   help="share of windows whose one arm or head moves as in another window (default 0.3)")
    s.add_argument("--p-posture", dest="p_posture", type=probability,
                   help="share of windows with a constant posture offset on some joints (default 0.3)")
    s.add_argument("--p-freeze", dest="p_freeze", type=probability,
                   help="share of windows whose one arm or head is held still (default 0.2)")
    s.add_argument("--posture-deg", dest="posture_deg", type=positive_float,
                   help="largest posture offset of a joint, degrees (default 40; the root: a turn of up to 90)")
    s.add_argument("--val-max-windows", dest="val_max_windows", type=positive_int, help="at most this many windows per validation set")
    s.add_argument("--force", action="store_true", help="start over in an OUT that already holds a run")
    s.add_argument("--device", help="cpu (default) or cuda (cuda:N): where the model trains")
    s.add_argument("--nproc", type=positive_int, help="train on N processes on this machine (torch.distributed; the batch "
                                             "is split among them); on several machines use torchrun with "
                                             "-m qtg_export.train_entry")
    s.add_argument("--quiet", action="store_true")


def build_parser():
    p = Parser(prog="qtg", description="Neural animation transitions: train, export, evaluate, generate.")
    from . import __version__
    p.add_argument("--version", action="version", version=f"qtg {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    from . import dataset as dataset_defaults  # numpy and the runtime only

    s = sub.add_parser("prepare", help="build the transition dataset cache from BVH clips")
    s.add_argument("--data", required=True, action="append",
                   help="folder of .bvh/.bvh.gz files, a .tar.xz archive of them, or a folder of archives; "
                        "repeat for several sources")
    s.add_argument("--out", required=True, help="output .npz cache (never one of --data, nor in a --data folder)")
    s.add_argument("--force", action="store_true", help="overwrite an existing --out (never an input)")
    s.add_argument("--transition", type=positive_int, default=30, help="default transition length T in frames (default 30)")
    s.add_argument("--holdout-kinds", default=",".join(dataset_defaults.DEFAULT_HOLDOUT_KINDS),
                   help="comma-separated motion kinds held out from training (default %(default)s; '' for none)")
    s.add_argument("--kind-pattern", default=dataset_defaults.KIND_PATTERN,
                   help="regular expression whose first group is a clip's kind in its file name (default %(default)s)")
    s.add_argument("--license", help="the data's licence, carried into the cache and the models "
                                     "(default: a LICENSE file beside the data, else 'unspecified')")
    s.add_argument("--attribution", help="the data's attribution (default: an ATTRIBUTION file beside the data, else 'unspecified')")
    s.add_argument("--joints", help="comma-separated model joints (default: every joint that moves, and the joints linking them)")
    add_units_arguments(s)
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_prepare)

    s = sub.add_parser("train", help="train QTG or RTN on a prepared cache")
    add_train_arguments(s)
    s.set_defaults(func=cmd_train)

    for name, module, help_text in COMMANDS:
        mod = importlib.import_module(f"{__package__}.{module}")
        s = sub.add_parser(name, help=help_text)
        getattr(mod, f"add_{name}_arguments", getattr(mod, "add_arguments", None))(s)
        s.set_defaults(func=getattr(mod, f"run_{name}", getattr(mod, "run", None)))
    return p


def main(argv=None):
    """Run ``qtg``; returns the exit code. A user error (:data:`USER_ERRORS`: a bad file,
    folder or value) is one line ``qtg COMMAND: error: ...`` on stderr and exit code 2;
    Ctrl-C is one line and 130; stdout's reader gone (``qtg ops | head -1``) is a quiet
    stop and 141, as a shell reports it; anything else is a bug and raises."""
    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        code = a.func(a) or 0
        sys.stdout.flush()  # here, not at exit, so that a closed pipe is seen below
        return code
    except USER_ERRORS as e:
        print(f"qtg {a.command}: error: {error_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"qtg {a.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        if not stdout_closed():
            raise  # another pipe (a worker's, a socket): a bug or a failure to see
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's own flush at exit fails no more
        return 141  # 128 + SIGPIPE


def stdout_closed():
    """Whether stdout is a pipe or socket whose reader has gone (poll's POLLERR)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll (Windows), no file descriptor
        return False


def error_line(e):
    """The message of exception ``e`` on one line (a KeyError's without its quotes)."""
    text = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
    return " / ".join(line.strip() for line in str(text).splitlines() if line.strip()) or type(e).__name__


if __name__ == "__main__":
    sys.exit(main())
