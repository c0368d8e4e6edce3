"""The training entry point for ``torchrun``: the options of ``qtg train``.

    torchrun --nnodes M --nproc-per-node N --rdzv-backend c10d --rdzv-endpoint HOST:PORT \\
        -m qtg_export.train_entry --data cache.npz --out runs/x --batch 256 ...

Each process reads its place from the variables torchrun sets (RANK, WORLD_SIZE,
LOCAL_RANK, MASTER_ADDR, MASTER_PORT; :mod:`qtg_export.distributed`); without them it
is one process, as ``qtg train``. ``--nproc`` is ``qtg train``'s own launcher and is
refused here under torchrun.
"""

import argparse
import os
import sys


def build_parser():
    from .cli import add_train_arguments

    p = argparse.ArgumentParser(prog="python -m qtg_export.train_entry",
                                description="qtg train, one process of a (torchrun) distributed run")
    add_train_arguments(p)
    return p


def main(argv=None):
    """Parse ``qtg train``'s options and train; a user error is one line on stderr, exit 2."""
    from .cli import cmd_train

    a = build_parser().parse_args(argv)
    try:
        return cmd_train(a) or 0
    except (ValueError, FileNotFoundError, KeyError) as e:
        print(f"qtg train: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    code = main()
    if os.environ.get("WORLD_SIZE", "1") != "1":  # one rank of several: leave the gloo group alive
        from .distributed import exit_now  # (see distributed.finish)

        exit_now(code)
    sys.exit(code)
