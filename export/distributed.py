"""Training on several processes and machines with ``torch.distributed``.

A process learns its place from the environment variables ``torchrun`` sets:
``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``.
``qtg train --nproc N`` starts N processes on this machine with the same variables
(:func:`launch`, through ``torch.multiprocessing``), so that on several machines

    torchrun --nnodes M --nproc-per-node N ... -m qtg_export.train_entry --data ... --out ...

runs the same code. Gradients are averaged by ``DistributedDataParallel`` (``gloo`` on
CPU, ``nccl`` on GPUs); :mod:`qtg_export.train` gives each rank its share of every
global batch and lets rank 0 alone validate and write files.
"""

import dataclasses
import logging
import os
import signal
import socket
import sys

ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@dataclasses.dataclass(frozen=True)
class World:
    """This process's place: ``rank`` of ``size`` processes, ``local_rank`` on its machine."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self):
        """Rank 0: the process that validates, logs and writes checkpoints."""
        return self.rank == 0

    def share(self, batch):
        """This rank's slice of a global batch of ``batch`` items (``batch`` divisible by
        ``size``): rank r takes items ``r * batch / size`` to ``(r + 1) * batch / size``."""
        if batch % self.size:
            raise ValueError(f"--batch {batch}: not divisible by the {self.size} processes "
                             "(each takes an equal share of every batch)")
        n = batch // self.size
        return slice(self.rank * n, (self.rank + 1) * n)


def from_environment(environ=None):
    """The :class:`World` the ``torchrun`` variables describe (one process without them)."""
    environ = os.environ if environ is None else environ
    try:
        size = int(environ.get("WORLD_SIZE", 1))
        rank = int(environ.get("RANK", 0))
        local = int(environ.get("LOCAL_RANK", rank))
    except ValueError:
        raise ValueError("RANK, WORLD_SIZE and LOCAL_RANK must be whole numbers "
                         f"(got {[environ.get(k) for k in ENV[:3]]})") from None
    if not 0 <= rank < size:
        raise ValueError(f"RANK {rank} is not in 0..WORLD_SIZE-1 (WORLD_SIZE {size})")
    return World(rank, size, local)


def backend(device):
    """``nccl`` for CUDA devices, ``gloo`` otherwise."""
    return "nccl" if str(device).startswith("cuda") else "gloo"


def init(world, device):
    """Join the process group of ``world`` (nothing for one process)."""
    import torch.distributed as dist

    if world.size > 1 and not dist.is_initialized():
        dist.init_process_group(backend(device), rank=world.rank, world_size=world.size)


def finish(world):
    """Wait for every rank (a barrier, so that no rank leaves while another still writes).

    The process group is left alive, and a process of several ranks ends by
    :func:`exit_now`: tearing a gloo group down can deadlock. Its destructor joins the
    group's worker thread while holding the GIL, and that thread may still be freeing a
    finished collective's tensors, which needs the GIL (seen here: a rank of ``qtg train
    --nproc 2`` hung in ``~ProcessGroupGloo`` when ``train`` returned and freed the DDP
    model, after ``destroy_process_group``; pytorch/pytorch#75097)."""
    import torch.distributed as dist

    if world.size > 1 and dist.is_initialized():
        dist.barrier()


def exit_now(code):
    """End this process with exit status ``code`` at once, after flushing stdout and
    stderr, without the interpreter's clean-up (where a live gloo group would be torn
    down: see :func:`finish`)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def any_true(world, flag, device="cpu"):
    """True on every rank when ``flag`` is true on any rank (one all-reduce): the stop
    decision (a signal, the time limit) is taken by all together."""
    if world.size == 1:
        return bool(flag)
    import torch
    import torch.distributed as dist

    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def mean(world, values, device="cpu"):
    """The mean over ranks of a dict of floats (the logged loss terms)."""
    if world.size == 1 or not values:
        return values
    import torch
    import torch.distributed as dist

    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return {k: float(v) / world.size for k, v in zip(keys, t.tolist())}


def free_port():
    """A free TCP port on this machine for ``MASTER_PORT``."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(local_rank, nproc, port, fn, args, kwargs, errors):
    """One process of :func:`launch`: the torchrun variables, then ``fn(*args, **kwargs)``;
    a user error (ValueError, FileNotFoundError) goes back to the parent as its message."""
    os.environ.update(RANK=str(local_rank), WORLD_SIZE=str(nproc), LOCAL_RANK=str(local_rank),
                      LOCAL_WORLD_SIZE=str(nproc), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    try:
        fn(*args, **kwargs)
    except (ValueError, FileNotFoundError, KeyError) as e:
        errors.put((local_rank, str(e.args[0]) if isinstance(e, KeyError) and e.args else str(e)))
        exit_now(2)
    exit_now(0)


def launch(nproc, fn, *args, **kwargs):
    """Run ``fn(*args, **kwargs)`` in ``nproc`` new processes on this machine, as
    ``torchrun --nproc-per-node nproc`` would. SIGINT and SIGTERM received here are passed
    on to the processes (which checkpoint and stop); a user error in any of them is raised
    here as a ValueError with its message (torch's own warning that it is terminating the
    other processes is silenced: the message says what went wrong)."""
    import torch.multiprocessing as mp

    ctx = mp.get_context("spawn")
    errors = ctx.SimpleQueue()
    procs = mp.start_processes(_worker, args=(nproc, free_port(), fn, args, kwargs, errors), nprocs=nproc,
                               join=False, start_method="spawn")

    def forward(signum, frame):
        for p in procs.processes:
            if p.is_alive():
                os.kill(p.pid, signum)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    spawn_log = logging.getLogger("torch.multiprocessing.spawn")
    level = spawn_log.level
    spawn_log.setLevel(logging.ERROR)
    try:
        while True:
            try:
                if procs.join():
                    break
            except mp.ProcessExitedException:
                if not errors.empty():
                    rank, message = errors.get()
                    raise ValueError(message) from None
                raise
    finally:
        spawn_log.setLevel(level)
        for s, h in old.items():
            signal.signal(s, h)
