"""Training: ``qtg train --data CACHE.npz --model qtg|rtn --out DIR``.

Loss (each weight is configuration):
- ``w_pose``: the paper's mean absolute error of the pose vectors of the T
  transition frames (normalised root translation and quaternions);
- ``w_pos``: mean per-joint global position error, in metres, through
  differentiable forward kinematics;
- ``w_vel``: mean per-joint error of global joint *velocities*, in metres per
  frame, over the whole run from the last past frame through the transition to
  the first target frame: this is the seam term, it makes the first and last
  generated frames continue the context's motion instead of jumping;
- ``w_recon``: auto-encoder reconstruction of the context poses (paper form only).

Defaults are the paper's optimiser: Adam, betas (0.5, 0.9), lr 1e-4, batch 32,
1000 epochs. Checkpoints are written atomically after every epoch (``last.pt``)
and whenever validation improves (``best.pt``); ``--resume`` continues from
``last.pt`` exactly (weights, optimiser, epoch, step in the epoch, random state).
"""

import io
import json
import os
import time

import numpy as np
import torch

from qtg_runtime import space
from qtg_runtime.bvh import atomic_write_bytes

from . import dataset as dataset_mod
from .model import build, global_positions

CHECKPOINT_VERSION = 1


def default_args():
    return dict(model="qtg", epochs=1000, batch=32, lr=1e-4, beta1=0.5, beta2=0.9, weight_decay=0.0,
                stride=5, val_stride=10, seed=0, w_pose=1.0, w_pos=1.0, w_vel=1.0, w_recon=1.0,
                latent=48, hidden=192, gru=48, base="hermite", window="sine", threads=1, max_minutes=None, max_steps=None,
                progress=True, val_max_windows=None, lr_decay_epochs=None)


def model_kwargs(args, ds):
    D = 3 + 4 * len(ds.joint_names)
    common = dict(pose_size=D, transition=ds.transition, root_mean=ds.root_mean, root_std=ds.root_std)
    if args["model"] == "qtg":
        return dict(common, latent=args["latent"], hidden=args["hidden"], gru=args["gru"], base=args["base"],
                    window=args.get("window", "none"))
    return common


def split_context(windows):
    """``(past (B, 2, D), transition (B, T, D), target (B, 2, D))`` of windows ``(B, L, D)``."""
    return windows[:, :space.PAST], windows[:, space.PAST:-space.TARGET], windows[:, -space.TARGET:]


class Losses:
    """The training loss terms on a batch of windows."""

    def __init__(self, model, offsets, parents, args):
        self.model = model
        self.offsets = torch.as_tensor(offsets, dtype=torch.float32)
        self.parents = [int(p) for p in parents]
        self.args = args

    def __call__(self, windows):
        past, truth, target = split_context(windows)
        pred = self.model(past, target)
        norm = self.model.norm
        terms = {"pose": (norm(pred) - norm(truth)).abs().mean()}
        full_pred = torch.cat([past[:, -1:], pred, target[:, :1]], dim=1)
        full_true = torch.cat([past[:, -1:], truth, target[:, :1]], dim=1)
        gp = global_positions(full_pred, self.offsets, self.parents) / 100.0
        gt = global_positions(full_true, self.offsets, self.parents) / 100.0
        terms["pos"] = (gp[:, 1:-1] - gt[:, 1:-1]).norm(dim=-1).mean()
        terms["vel"] = ((gp[:, 1:] - gp[:, :-1]) - (gt[:, 1:] - gt[:, :-1])).norm(dim=-1).mean()
        weights = {"pose": self.args["w_pose"], "pos": self.args["w_pos"], "vel": self.args["w_vel"]}
        if getattr(self.model, "base", None) == "none" and self.args["w_recon"] > 0:
            ctx = norm(torch.cat([past, target], dim=1))
            terms["recon"] = (self.model.reconstruct(ctx) - ctx).abs().mean()
            weights["recon"] = self.args["w_recon"]
        total = sum(weights[k] * v for k, v in terms.items())
        return total, {k: float(v.detach()) for k, v in terms.items()}


@torch.inference_mode()
def mpjpe_cm(model, windows, offsets, parents, batch=1024):
    """Mean per-joint global position error in cm over the transition frames."""
    if len(windows) == 0:
        return float("nan")
    offsets = torch.as_tensor(offsets, dtype=torch.float32)
    parents = [int(p) for p in parents]
    total = 0.0
    for i in range(0, len(windows), batch):
        w = torch.as_tensor(windows[i:i + batch])
        past, truth, target = split_context(w)
        pred = model(past, target)
        err = (global_positions(pred, offsets, parents) - global_positions(truth, offsets, parents)).norm(dim=-1)
        total += float(err.mean(dim=(1, 2)).sum())
    return total / len(windows)


def _atomic_torch_save(obj, path):
    """``torch.save`` through the project's one atomic writer (temporary file, rename)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path):
    """Load a checkpoint safely (``weights_only=True``: no pickled code; NumPy
    scalars, which older checkpoints carry in the optimiser's learning rate, are
    the only extra type allowed)."""
    numpy_scalars = [np._core.multiarray.scalar, np.dtype, type(np.dtype(np.float64))]
    with torch.serialization.safe_globals(numpy_scalars):
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: checkpoint version {ckpt.get('version')}, expected {CHECKPOINT_VERSION}")
    return ckpt


def model_from_checkpoint(ckpt):
    """The model of a checkpoint, in eval mode."""
    kw = dict(ckpt["model_config"])
    kind = ckpt["kind"]
    stats = ckpt["stats"]
    if kind == "rtn":
        kw["decoder"] = tuple(kw["decoder"])
    model = build(kind, **kw, root_mean=np.array(stats["root_mean"]), root_std=np.array(stats["root_std"]))
    # Buffers computed from the configuration (the blend, the seam window) may be
    # absent from checkpoints written before they existed: keep the computed ones.
    missing, unexpected = model.load_state_dict(ckpt["model"], strict=False)
    derived = {"blend", "window"}
    if unexpected or set(missing) - derived:
        raise ValueError(f"checkpoint does not fit a {kind} model: missing {sorted(set(missing) - derived)}, "
                         f"unexpected {sorted(unexpected)}")
    return model.eval()


def train(data, out, resume=False, **overrides):
    """Train a model; returns the path of the best checkpoint. See the module docstring."""
    args = default_args()
    unknown = set(overrides) - set(args)
    if unknown:
        raise ValueError(f"unknown training options: {sorted(unknown)}")
    args.update({k: v for k, v in overrides.items() if v is not None or k in ("max_minutes", "max_steps")})
    os.makedirs(out, exist_ok=True)
    last_path, best_path, log_path = (os.path.join(out, n) for n in ("last.pt", "best.pt", "log.jsonl"))
    ckpt = None
    if resume:
        if not os.path.exists(last_path):
            raise FileNotFoundError(f"--resume: no checkpoint at {last_path}")
        ckpt = load_checkpoint(last_path)
        saved = dict(ckpt["args"])
        # The run's own settings win, except the limits of this sitting.
        for k in ("max_minutes", "max_steps", "progress", "threads"):
            saved[k] = args[k]
        args = saved
    torch.set_num_threads(int(args["threads"]))
    torch.manual_seed(args["seed"])

    ds = dataset_mod.load(data)
    train_w = ds.windows("train", stride=args["stride"])
    val_w = ds.windows("val", stride=args["val_stride"])
    hold_w = ds.windows("holdout", stride=args["val_stride"])
    if args["val_max_windows"]:
        val_w, hold_w = val_w[:args["val_max_windows"]], hold_w[:args["val_max_windows"]]
    if len(train_w) == 0:
        raise ValueError(f"{data}: no training windows (split 'train' is empty or its clips are too short)")

    model = build(args["model"], **model_kwargs(args, ds))
    opt = torch.optim.Adam(model.parameters(), lr=args["lr"], betas=(args["beta1"], args["beta2"]),
                           weight_decay=args["weight_decay"])
    rng = np.random.default_rng(args["seed"])
    epoch, step_in_epoch, global_step, best = 0, 0, 0, float("inf")
    epoch_rng_state = rng.bit_generator.state
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        epoch, step_in_epoch, global_step, best = ckpt["epoch"], ckpt["step_in_epoch"], ckpt["global_step"], ckpt["best"]
        epoch_rng_state = ckpt["epoch_rng_state"]
        torch.set_rng_state(ckpt["torch_rng"])
    losses = Losses(model, ds.offsets, ds.parents, args)
    stats = {"root_mean": ds.root_mean.tolist(), "root_std": ds.root_std.tolist()}

    def checkpoint(path):
        _atomic_torch_save({
            "version": CHECKPOINT_VERSION, "kind": args["model"], "model_config": model.config,
            "model": model.state_dict(), "optimizer": opt.state_dict(), "args": args,
            "epoch": epoch, "step_in_epoch": step_in_epoch, "global_step": global_step, "best": best,
            "epoch_rng_state": epoch_rng_state, "torch_rng": torch.get_rng_state(), "stats": stats,
            "skeleton": {"names": ds.joint_names, "parents": ds.parents.tolist(), "offsets": ds.offsets.tolist()},
            "fps": ds.fps, "data": os.path.basename(str(data)), "license": dataset_mod.LICENSE,
            "attribution": dataset_mod.ATTRIBUTION,
        }, path)

    steps_per_epoch = int(np.ceil(len(train_w) / args["batch"]))
    bar = None
    if args["progress"]:
        from tqdm import tqdm
        bar = tqdm(total=args["epochs"], initial=epoch, desc=f"train {args['model']}", unit="epoch")
    t_start = time.perf_counter()
    stop = False
    while epoch < args["epochs"] and not stop:
        rng.bit_generator.state = epoch_rng_state
        perm = rng.permutation(len(train_w))
        model.train()
        sums, n = {}, 0
        lr = args["lr"]
        if args["lr_decay_epochs"]:
            lr = float(args["lr"] * 0.5 * (1 + np.cos(np.pi * min(epoch / args["lr_decay_epochs"], 1.0))))
        for group in opt.param_groups:
            group["lr"] = lr
        while step_in_epoch < steps_per_epoch:
            idx = perm[step_in_epoch * args["batch"]:(step_in_epoch + 1) * args["batch"]]
            loss, terms = losses(torch.as_tensor(train_w[idx]))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step_in_epoch += 1
            global_step += 1
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
            n += 1
            out_of_time = args["max_minutes"] and (time.perf_counter() - t_start) > 60 * args["max_minutes"]
            if (args["max_steps"] and global_step >= args["max_steps"]) or out_of_time:
                stop = True
                break
        if step_in_epoch >= steps_per_epoch:
            epoch += 1
            step_in_epoch = 0
            epoch_rng_state = rng.bit_generator.state
            model.eval()
            val = mpjpe_cm(model, val_w, ds.offsets, ds.parents)
            hold = mpjpe_cm(model, hold_w, ds.offsets, ds.parents)
            score = float(np.nanmean([val, hold]))
            record = {"epoch": epoch, "step": global_step, "lr": lr, **{k: v / max(n, 1) for k, v in sums.items()},
                      "val_mpjpe_cm": val, "holdout_mpjpe_cm": hold, "seconds": round(time.perf_counter() - t_start, 1)}
            with open(log_path, "a") as f:
                f.write(json.dumps(record) + "\n")
            if score < best:
                best = score
                checkpoint(best_path)
            if bar is not None:
                bar.set_postfix(loss=f"{record['loss']:.4f}", val_cm=f"{val:.2f}", holdout_cm=f"{hold:.2f}")
                bar.update(1)
        checkpoint(last_path)
    if bar is not None:
        bar.close()
    if not os.path.exists(best_path):
        checkpoint(best_path)
    return best_path
