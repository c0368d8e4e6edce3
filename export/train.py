"""Training: ``qtg train --data CACHE.npz --model qtg|rtn --out DIR``.

Each step draws a batch of windows of one transition length ``N`` (uniform in
``--lengths``, default 5-60 frames) from the training clips, cut on the fly: a clip and
a first frame drawn uniformly over every window that fits, optionally augmented
(:mod:`qtg_export.augment`: the clip's left/right mirror image, played backwards, at
another tempo, with one arm or the head moving as in another window of the batch, with
a constant posture offset on some joints, or with one arm or the head held still), then
relativised to its first frame (:mod:`qtg_runtime.space`).
A mirrored clip counts as the mirrored kind (``wave-left-hand`` -> ``wave-right-hand``)
and is never drawn when that kind is held out; so does a window with a limb held still
(``wave-both-hands`` with its left arm still is ``wave-right-hand``), mirrored or not. A
spliced window has no kind of its own: its limb may come from any training clip (a
both-hands wave's right arm on a body that stands still moves much as a right-hand wave
does).

Loss (each weight is configuration):
- ``w_pose``: the paper's mean absolute error of the pose vectors of the N
  transition frames (normalised root translation and quaternions);
- ``w_pos``: mean per-joint global position error, in metres, through
  differentiable forward kinematics on each window's own skeleton;
- ``w_vel``: mean per-joint error of global joint *velocities*, in metres per
  frame, over the whole run from the last past frame through the transition to
  the first target frame: this is the seam term, it makes the first and last
  generated frames continue the context's motion instead of jumping;
- ``w_recon``: auto-encoder reconstruction of the context poses (paper form only);
- ``w_safe`` (default 0: off): a hinge on being no better than interpolation, per window:
  ``relu(e / e_interp - (1 - safe_margin))`` of the window's mean per-joint position error
  ``e`` over interpolation's ``e_interp`` (:func:`qtg_runtime.baselines.interpolation`, the
  blend the safety gate falls back to) on the same window; a ratio, so that a 1 cm gesture
  counts like a 12 cm run. It pushes the model to leave alone what it cannot improve on;
- ``length_power`` ``P`` (default 0): the step's whole loss times ``(time_scale / N) ** P``, so
  that the long transitions' larger errors need not outweigh the short ones' (the errors grow
  about as ``N ** 0.66`` here).

Validation, after every epoch: the val split and the held-out kinds, at 10, 30 and 60
frames; the score that picks ``best.pt`` is the mean over (split, length, kind) of the
model's MPJPE over interpolation's on the same windows, so a 1 cm gesture error and a
12 cm run error count alike.

Defaults are the paper's optimiser: Adam, betas (0.5, 0.9), lr 1e-4, batch 32,
1000 epochs (an epoch: as many steps as the 30-frame windows at ``--stride`` fill).
``--init CKPT`` fine-tunes: the run starts from that checkpoint's weights and settings (its
model sizes, lengths, loss weights, ...; the options given now override them), or from a
weight file's (``--init qtg.npz``: the network without its gate, the settings it records;
:func:`qtg_export.checkpoint.from_weight_file`), with a fresh
optimiser and schedule, epoch 0, in a new run folder; its checkpoints' ``init`` records where it
started (``checkpoint``, ``epoch``, ``global_step``: the steps before the fine-tune's own).
A larger ``--hidden`` with ``--init`` first widens the QTG's encoder and decoder to that many
hidden units without changing what the model computes (:func:`qtg_export.model.widen_hidden`).

Checkpoints are written atomically after every epoch (``last.pt``), whenever the score
improves (``best.pt``), and on SIGINT/SIGTERM; ``--resume`` continues from ``last.pt``
exactly (weights, optimiser, epoch, step in the epoch, random state), and may extend
the schedule (``--epochs``, ``--lr-decay-epochs``).

Several processes (``--nproc N``, or ``torchrun ... -m qtg_export.train_entry``; see
:mod:`qtg_export.distributed`): every rank draws the same global batch of ``--batch``
windows from the one random stream and cuts and trains on its equal share;
``DistributedDataParallel`` averages the gradients, so N processes make the update of
one (to float rounding). Rank 0 alone validates, logs (with ``world_size``) and writes
checkpoints, which hold nothing rank-specific: a run resumes on any number of
processes. The stop decision (a signal to any rank, the time limit) is taken by all.
``--device cuda`` trains on the GPU (``nccl`` between processes), the same code.

Memory: the cache's frames are memory-mapped (:func:`qtg_export.dataset.load`) and only
the drawn windows are read and augmented, so a training process's own memory does not
grow with the data (validation holds at most ``--val-max-windows`` windows per set).
"""

import json
import os
import signal
import time

import numpy as np
import torch

from qtg_runtime import baselines, quat, skeleton, space
from qtg_runtime.feet import find_feet, side

from . import augment
from . import checkpoint as ckpt_mod
from . import dataset as dataset_mod
from . import distributed, paths
from .model import build, global_positions, widen_hidden

CHECKPOINT_VERSION = ckpt_mod.VERSION
VAL_LENGTHS = (10, 30, 60)
# Options a resumed run takes from the command line; every other option is the run's own.
SITTING = ("max_minutes", "max_steps", "progress", "threads", "device")
EXTENDABLE = ("epochs", "lr_decay_epochs")
SAFE_FLOOR_M = 2e-3  # interpolation's error below this (2 mm: a still pose) counts as this in w_safe's ratio


def default_args():
    return dict(model="qtg", epochs=1000, batch=32, lr=1e-4, beta1=0.5, beta2=0.9, weight_decay=0.0,
                stride=5, val_stride=10, seed=0, w_pose=1.0, w_pos=1.0, w_vel=1.0, w_recon=1.0, w_safe=0.0, safe_margin=0.1,
                latent=48, hidden=192, gru=48, base="hermite", window="sine", threads=1, max_minutes=None, max_steps=None,
                progress=True, val_max_windows=None, lr_decay_epochs=None, lengths="5-60", time_scale=30, length_power=0.0,
                augment="mirror,reverse,tempo", p_mirror=0.5, p_reverse=0.25, p_tempo=0.5, p_splice=0.3, tempo="0.8-1.25",
                p_posture=0.3, posture_deg=40.0, p_freeze=0.2,
                device="cpu", init=None)


def parse_range(text, what, cast=int):
    """``"5-60"`` -> ``(5, 60)``; ``"30"`` -> ``(30, 30)``."""
    try:
        lo, _, hi = str(text).partition("-")
        lo, hi = cast(lo), cast(hi or lo)
    except ValueError:
        raise ValueError(f"{what}: expected A-B or A, got {text!r}") from None
    if not 0 < lo <= hi:
        raise ValueError(f"{what}: expected 0 < A <= B, got {text!r}")
    return lo, hi


def augmentations(args):
    """The set of augmentations named in ``args['augment']``."""
    names = {a for a in str(args["augment"] or "").split(",") if a and a != "none"}
    unknown = names - {"mirror", "reverse", "tempo", "splice", "posture", "freeze"}
    if unknown:
        raise ValueError(f"--augment: unknown {sorted(unknown)}; use mirror, reverse, tempo, splice, posture, freeze "
                         "or none")
    return names


def model_kwargs(args, ds):
    D = 3 + 4 * len(ds.joint_names)
    common = dict(pose_size=D, transition=ds.transition, root_mean=ds.root_mean, root_std=ds.root_std)
    if args["model"] == "qtg":
        return dict(common, latent=args["latent"], hidden=args["hidden"], gru=args["gru"], base=args["base"],
                    window=args["window"], time_scale=args["time_scale"])
    return common


def split_context(windows):
    """``(past (B, 2, D), transition (B, N, D), target (B, 2, D))`` of windows ``(B, L, D)``."""
    return windows[:, :space.PAST], windows[:, space.PAST:-space.TARGET], windows[:, -space.TARGET:]


# ----------------------------------------------------------------------------- windows

class Sampler:
    """Training windows of any length cut on the fly from the clips of one split.

    ``sample(rng, n, batch, part)`` -> ``(windows (b, n + 4, D) float32, offsets (b, J, 3))``:
    model-space pose vectors and each window's skeleton offsets. The random draws are
    those of the whole batch of ``batch`` windows, so every process of a distributed run
    draws the same batch from the same stream; ``part`` (a slice, default all) selects
    the windows this process cuts and augments. Only the drawn frames are read from the
    (memory-mapped) cache and mirrored: memory does not grow with the data."""

    def __init__(self, ds, split, args):
        self.ds = ds
        self.clips = np.array(ds.clips(split), dtype=int)
        if not len(self.clips):
            raise ValueError(f"split {split!r} has no clips")
        self.aug = augmentations(args)
        self.p_mirror, self.p_reverse, self.p_tempo = args["p_mirror"], args["p_reverse"], args["p_tempo"]
        self.p_splice, self.p_posture, self.p_freeze = args["p_splice"], args["p_posture"], args["p_freeze"]
        self.posture_angle = np.deg2rad(args["posture_deg"])
        self.tempo = parse_range(args["tempo"], "--tempo", float)
        self.pos, self.rot = ds.data["root_pos"], ds.data["rot"]  # (F, 3), (F, J, 4), maybe memory-mapped
        self.offsets = ds.clip_offsets[None]  # (variants, C, J, 3)
        self.mirrorable = np.zeros(len(ds.names), bool)
        if "mirror" in self.aug:
            self.twin = augment.mirror_pairs(ds.joint_names)
            self.planes = augment.mirror_planes(ds.offsets, ds.parents, self.twin, rot=self._sample_frames())
            self.offsets = np.stack([ds.clip_offsets, augment.mirror_offsets(ds.clip_offsets, ds.parents, self.twin,
                                                                             self.planes)])
            held = set(ds.holdout_kinds)
            self.mirrorable = np.array([dataset_mod.mirror_kind(k) not in held for k in ds.kinds])
        self.limbs = np.zeros((0, len(ds.parents)), bool)
        uses = ",".join(sorted({"splice", "freeze"} & self.aug))  # the augmentations that need the limbs
        if uses:
            legs = find_feet(ds.joint_names, ds.parents)
            if legs is None:
                raise ValueError(f"--augment {uses}: the joint names show no feet (qtg_runtime.feet.find_feet), "
                                 "and it must leave the legs alone")
            self.limbs = augment.limbs(ds.parents, [leg.ankle for leg in legs])
            if not len(self.limbs):
                raise ValueError(f"--augment {uses}: the rig has no limb to use (an arm or a head that branches "
                                 "off the body and holds no foot)")
        if "freeze" in self.aug:
            self.freezable, self.frozen_mirrorable = self._freezable(ds)

    def _freezable(self, ds):
        """``(freezable, mirrorable)``, each ``(clips, limbs)`` bool: whether a clip may have
        the limb held still, and the window so made be mirrored, without becoming a held-out
        kind by name (:func:`qtg_export.dataset.frozen_kind`, ``mirror_kind``): a both-hands
        wave with its left arm still is a right-hand wave."""
        held = set(ds.holdout_kinds)
        sides = [side(ds.joint_names[int(np.argmax(mask))]) for mask in self.limbs]
        frozen = [[dataset_mod.frozen_kind(k, s) for s in sides] for k in ds.kinds]
        freezable = np.array([[f not in held for f in row] for row in frozen], bool).reshape(len(ds.kinds), -1)
        mirrorable = np.array([[dataset_mod.mirror_kind(f) not in held for f in row] for row in frozen],
                              bool).reshape(len(ds.kinds), -1)
        return freezable, mirrorable

    def _sample_frames(self, n=2000):
        """Local rotations ``(n, J, 4)`` of frames spread evenly over the split's clips (at
        most ``n``): what :func:`qtg_export.augment.mirror_planes` chooses the mirrored
        joints' frames by."""
        frames = np.concatenate([np.arange(self.ds.starts[c], self.ds.starts[c + 1]) for c in self.clips])
        pick = frames[np.linspace(0, len(frames) - 1, min(n, len(frames))).astype(int)]
        return np.asarray(self.rot[pick], np.float64)

    def draw(self, rng, n, batch):
        """The random choices of one batch: ``(rate, clip (B,), first (B,), mirrored (B,) bool,
        reversed (B,) bool, splice)``, ``splice`` None or ``(donor (B,), joints (B, J) bool)``:
        each window takes the local rotations of ``joints`` (one limb, or none) from the
        window ``donor`` of the batch, before it is mirrored or reversed. The stream is
        consumed in this order."""
        L = space.PAST + n + space.TARGET
        rate = 1.0
        if "tempo" in self.aug and rng.random() < self.p_tempo:
            lo, hi = self.tempo
            rate = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        span = (L - 1) * rate  # source frames a window covers
        room = np.floor(self.ds.lengths[self.clips] - 1 - span + 1e-9).astype(int) + 1  # first frames that fit
        room = np.maximum(room, 0)
        if room.sum() == 0:
            raise ValueError(f"no training clip is long enough for a window of {L} frames")
        pick = rng.choice(len(self.clips), size=batch, p=room / room.sum())
        clip = self.clips[pick]
        first = np.floor(rng.random(batch) * room[pick]).astype(int)
        mirrored = np.zeros(batch, bool)
        if "mirror" in self.aug:
            mirrored = (rng.random(batch) < self.p_mirror) & self.mirrorable[clip]
        backwards = np.zeros(batch, bool)
        if "reverse" in self.aug:
            backwards = rng.random(batch) < self.p_reverse
        splice = None
        if "splice" in self.aug:
            donor = rng.integers(batch, size=batch)
            limb = rng.integers(len(self.limbs), size=batch)
            splice = donor, self.limbs[limb] & (rng.random(batch) < self.p_splice)[:, None]
        return rate, clip, first, mirrored, backwards, splice

    def draw_posture(self, rng, batch):
        """The posture offsets of one batch (drawn after :meth:`draw`'s choices):
        :func:`qtg_export.augment.random_posture` with ``p_posture`` and ``posture_deg``,
        or None without ``posture``."""
        if "posture" not in self.aug:
            return None
        return augment.random_posture(rng, batch, len(self.ds.parents), self.p_posture, self.posture_angle, skeleton.UP)

    def draw_freeze(self, rng, batch, clip):
        """The held-still limbs of one batch (drawn after :meth:`draw_posture`'s), or None
        without ``freeze``: ``(joints (B, J) bool, hold (B,) in [0, 1), mirror_ok (B,) bool)``:
        a share ``p_freeze`` of the windows keep one limb (an arm or the head) at its pose on
        frame ``floor(hold L)`` of the window; ``mirror_ok`` is False where mirroring such a
        window would make a held-out kind (:meth:`_freezable`). A window that holding the
        limb still would make a held-out kind keeps it moving."""
        if "freeze" not in self.aug:
            return None
        limb = rng.integers(len(self.limbs), size=batch)
        hold = rng.random(batch)
        on = (rng.random(batch) < self.p_freeze) & self.freezable[clip, limb]
        return self.limbs[limb] & on[:, None], hold, ~on | self.frozen_mirrorable[clip, limb]

    def cut(self, clip, first, L, rate):
        """World-space ``(root_pos (b, L, 3), rot (b, L, J, 4))`` float64 of the windows of
        ``L`` frames from frame ``first`` of ``clip``, ``rate`` source frames apart
        (linear / slerp between frames)."""
        times = first[:, None] + np.arange(L) * rate  # (b, L) source frames
        base = self.ds.starts[clip][:, None]
        last = self.ds.lengths[clip][:, None] - 1
        i0 = np.minimum(np.floor(times).astype(int), last)
        pos, rot = self._frames(base + i0)
        if rate == 1.0:
            return pos, rot
        pos1, rot1 = self._frames(base + np.minimum(i0 + 1, last))
        a = times - i0
        return pos * (1 - a[..., None]) + pos1 * a[..., None], quat.slerp(rot, rot1, np.broadcast_to(a[..., None], rot.shape[:-1]))

    def _frames(self, index):
        """``(root_pos (..., 3), rot (..., J, 4))`` float64 of the cache's frames ``index``."""
        return np.asarray(self.pos[index], np.float64), np.asarray(self.rot[index], np.float64)

    def sample(self, rng, n, batch, part=slice(None)):
        L = space.PAST + n + space.TARGET
        rate, clip, first, mirrored, backwards, splice = self.draw(rng, n, batch)
        posture = self.draw_posture(rng, batch)
        freeze = self.draw_freeze(rng, batch, clip)
        donor_clip, donor_first = clip, first
        clip, first, mirrored, backwards = clip[part], first[part], mirrored[part], backwards[part]
        pos, rot = self.cut(clip, first, L, rate)
        if splice is not None:
            donor, joints = splice[0][part], splice[1][part]
            some = joints.any(axis=1)
            if some.any():
                _, donor_rot = self.cut(donor_clip[donor[some]], donor_first[donor[some]], L, rate)
                rot[some] = augment.splice(rot[some], donor_rot, joints[some])
        if freeze is not None:
            joints, hold, mirror_ok = freeze[0][part], freeze[1][part], freeze[2][part]
            some = joints.any(axis=1)
            if some.any():
                rot[some] = augment.freeze(rot[some], joints[some], np.floor(hold[some] * L).astype(int))
            mirrored = mirrored & mirror_ok
        if posture is not None:
            offsets, before = posture[0][part], posture[1][part]
            some = (offsets[..., 0] != 1.0).any(axis=1)
            rot[some] = augment.posture(rot[some], offsets[some], before[some])
        if mirrored.any():
            pos[mirrored], rot[mirrored] = augment.mirror(pos[mirrored], rot[mirrored], self.ds.parents, self.twin,
                                                          self.planes)
        pos[backwards], rot[backwards] = pos[backwards, ::-1], rot[backwards, ::-1]
        pos, rot, _, _ = space.relativise(pos, rot)
        return space.pack(pos, rot).astype(np.float32), self.offsets[mirrored.astype(int), clip]


def count_windows(ds, split, stride, length=None):
    """How many windows of ``2 + length + 2`` frames (default: the cache's transition) at
    ``stride`` the clips of ``split`` hold (:meth:`Dataset.window_index`'s length, without
    building it)."""
    L = ds.window_length if length is None else space.PAST + length + space.TARGET
    lengths = ds.lengths[np.array(ds.clips(split), dtype=int)]
    return int(np.maximum((lengths - L) // stride + 1, 0).sum())


class Validation:
    """Fixed windows of the val split and the held-out kinds at :data:`VAL_LENGTHS`,
    with interpolation's error on each (computed once)."""

    def __init__(self, ds, args):
        self.sets = []  # (split, length, windows (N, L, D), offsets (N, J, 3), kinds (N,), interpolation (N,))
        parents = [int(p) for p in ds.parents]
        for split in ("val", "holdout"):
            for n in VAL_LENGTHS:
                index = ds.window_index(split, args["val_stride"], n)
                if args["val_max_windows"]:
                    keep = np.linspace(0, len(index) - 1, min(len(index), args["val_max_windows"])).astype(int)
                    index = index[keep] if len(index) else index
                if not len(index):
                    continue
                w = ds.windows(index=index, length=n)
                off = ds.clip_offsets[index[:, 0]]
                past, truth, target = split_context(w.astype(np.float64))
                err = joint_errors(interpolate_pose(past, target, n), truth, off, parents)
                kinds = np.array([ds.kinds[i] for i in index[:, 0]])
                self.sets.append((split, n, w, off, kinds, err))
        self.parents = parents

    def __call__(self, model):
        """``(score, record)``: the mean per-kind ratio to interpolation, and the MPJPE
        (cm) of each split and length."""
        ratios, record = [], {}
        for split, n, w, off, kinds, interp in self.sets:
            err = mpjpe_windows(model, w, off, self.parents, n)
            record[f"{split}_{n}_mpjpe_cm"] = round(float(err.mean()), 4)
            for k in np.unique(kinds):
                sel = kinds == k
                ratios.append(err[sel].mean() / max(interp[sel].mean(), 1e-9))
        return (float(np.mean(ratios)) if ratios else float("nan")), record


def interpolate_pose(past, target, n):
    """Interpolation (:func:`qtg_runtime.baselines.interpolation`) of model-space context
    ``(N, 2, D)`` each, as pose vectors ``(N, n, D)``."""
    root, rot = baselines.interpolation(*space.unpack(past), *space.unpack(target), length=n)
    return space.pack(root, rot)


def joint_errors(pred, truth, offsets, parents):
    """``(N,)`` mean per-joint position error (cm) of pose vectors ``(N, n, D)`` on the
    skeletons ``offsets`` ``(N, J, 3)``."""
    gp = space.global_positions(*space.unpack(pred), offsets[:, None], parents)
    gt = space.global_positions(*space.unpack(truth), offsets[:, None], parents)
    return np.linalg.norm(gp - gt, axis=-1).mean(axis=(1, 2))


@torch.no_grad()  # not inference_mode: the model keeps constants made here, and training uses them later
def mpjpe_windows(model, windows, offsets, parents, n, batch=1024):
    """``(N,)`` mean per-joint global position error (cm) over the transition frames of
    windows ``(N, n + 4, D)`` on their skeletons ``offsets`` ``(N, J, 3)`` (on the model's device)."""
    out = []
    device = next(model.parameters()).device
    for i in range(0, len(windows), batch):
        w = torch.as_tensor(windows[i:i + batch], device=device)
        off = torch.as_tensor(offsets[i:i + batch], dtype=torch.float32, device=device)[:, None]
        past, truth, target = split_context(w)
        pred = model(past, target, length=n)
        err = (global_positions(pred, off, parents) - global_positions(truth, off, parents)).norm(dim=-1)
        out.append(err.mean(dim=(1, 2)).cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0)


# ----------------------------------------------------------------------------- loss

class Losses:
    """The training loss terms on a batch of windows ``(B, n + 4, D)`` with their
    skeletons ``offsets`` ``(B, J, 3)`` (or one ``(J, 3)`` for all)."""

    def __init__(self, model, parents, args):
        self.net = model  # what runs the forward pass: the model, or its DistributedDataParallel wrapper
        self.model = getattr(model, "module", model)
        self.parents = [int(p) for p in parents]
        self.args = args

    def __call__(self, windows, offsets):
        past, truth, target = split_context(windows)
        pred = self.net(past, target, length=truth.shape[1])
        norm = self.model.norm
        terms = {"pose": (norm(pred) - norm(truth)).abs().mean()}
        off = torch.as_tensor(offsets, dtype=torch.float32, device=windows.device)
        off = off[:, None] if off.dim() == 3 else off
        full_pred = torch.cat([past[:, -1:], pred, target[:, :1]], dim=1)
        full_true = torch.cat([past[:, -1:], truth, target[:, :1]], dim=1)
        gp = global_positions(full_pred, off, self.parents) / 100.0
        gt = global_positions(full_true, off, self.parents) / 100.0
        distance = (gp[:, 1:-1] - gt[:, 1:-1]).norm(dim=-1)  # (B, n, J) metres
        terms["pos"] = distance.mean()
        terms["vel"] = ((gp[:, 1:] - gp[:, :-1]) - (gt[:, 1:] - gt[:, :-1])).norm(dim=-1).mean()
        weights = {"pose": self.args["w_pose"], "pos": self.args["w_pos"], "vel": self.args["w_vel"]}
        if self.args.get("w_safe"):
            error = distance.mean(dim=(1, 2))  # (B,)
            terms["safe"] = torch.relu(error / self._interpolation_error(past, target, gt[:, 1:-1], off)
                                       - (1.0 - self.args["safe_margin"])).mean()
            weights["safe"] = self.args["w_safe"]
        if getattr(self.model, "base", None) == "none" and self.args["w_recon"] > 0:
            ctx = norm(torch.cat([past, target], dim=1))
            terms["recon"] = (self.model.reconstruct(ctx) - ctx).abs().mean()
            weights["recon"] = self.args["w_recon"]
        total = sum(weights[k] * v for k, v in terms.items())
        if self.args.get("length_power"):
            total = total * (self.args["time_scale"] / truth.shape[1]) ** self.args["length_power"]
        return total, {k: float(v.detach()) for k, v in terms.items()}

    @torch.no_grad()
    def _interpolation_error(self, past, target, truth_pos, offsets):
        """``(B,)`` interpolation's mean per-joint position error (metres, at least
        :data:`SAFE_FLOOR_M`) on windows with global positions ``truth_pos (B, n, J, 3)``."""
        n = truth_pos.shape[1]
        interp = interpolate_pose(past.cpu().numpy(), target.cpu().numpy(), n)
        gi = global_positions(torch.as_tensor(interp, dtype=past.dtype, device=past.device), offsets, self.parents) / 100.0
        return (gi - truth_pos).norm(dim=-1).mean(dim=(1, 2)).clamp_min(SAFE_FLOOR_M)


# ----------------------------------------------------------------------------- checkpoints

def load_checkpoint(path):
    """A checkpoint, loaded safely (:func:`qtg_export.checkpoint.load`)."""
    return ckpt_mod.load(path)


def model_from_checkpoint(ckpt):
    """The model of a checkpoint, in eval mode (:func:`qtg_export.checkpoint.build_model`)."""
    return ckpt_mod.build_model(ckpt)


def _resume_args(ckpt, args, given, path):
    """The resumed run's arguments: its own, with this sitting's limits and the schedule
    options given now (``--epochs``, ``--lr-decay-epochs``: the cosine schedule is
    recomputed from the new values, so the learning rate continues from where the new
    curve is at the current epoch)."""
    saved = dict(default_args(), **ckpt["args"])
    for k in SITTING:
        saved[k] = args[k]
    for k in EXTENDABLE:
        if k in given:
            saved[k] = given[k]
    conflict = sorted(k for k in given if k not in SITTING + EXTENDABLE and given[k] != saved.get(k))
    if conflict:
        raise ValueError(f"--resume: {', '.join('--' + k.replace('_', '-') for k in conflict)} differ from the run's "
                         f"own settings in {path}; only {', '.join('--' + k.replace('_', '-') for k in EXTENDABLE)} "
                         "and the limits of a sitting can change")
    if saved["epochs"] < ckpt["epoch"]:
        raise ValueError(f"--resume --epochs {saved['epochs']}: the run in {path} has already done {ckpt['epoch']} epochs")
    return saved


def learning_rate(args, epoch):
    """The learning rate of an epoch: ``lr``, with a cosine decay to 0 over ``lr_decay_epochs``."""
    if not args["lr_decay_epochs"]:
        return float(args["lr"])
    return float(args["lr"] * 0.5 * (1 + np.cos(np.pi * min(epoch / args["lr_decay_epochs"], 1.0))))


class _Interrupt:
    """SIGINT/SIGTERM set a flag; the loop checkpoints and stops at the next step."""

    def __init__(self):
        self.signal = None

    def __enter__(self):
        self.old = {s: signal.signal(s, self._set) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _set(self, signum, frame):
        self.signal = signum

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)


# ----------------------------------------------------------------------------- the loop

def torch_device(name):
    """The ``torch.device`` of ``--device`` (``cpu``, ``cuda`` or ``cuda:N``); a clear error
    when CUDA is asked for and not there."""
    name = str(name or "cpu")
    if name != "cpu" and not name.startswith("cuda"):
        raise ValueError(f"--device: expected cpu or cuda, got {name!r}")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: no CUDA device is available to torch {torch.__version__} "
                         f"(torch.cuda.is_available() is False); use --device cpu")
    return torch.device(name)


def _on_device(model, device):
    """``model`` moved to ``device``, with the constants it makes per transition length
    (blend weights, seam window: CPU tensors made on first use) moved there too."""
    model = model.to(device)
    make = getattr(model, "_constant", None)
    if device.type != "cpu" and make is not None:
        model._constant = lambda *a, **k: make(*a, **k).to(device)
    return model


def _check_args(args):
    """Refuse the options that need no data to be found wrong (the ones the data decides,
    e.g. that the rig has feet for ``--augment splice``, are the sampler's)."""
    for k in ("batch", "epochs", "stride", "val_stride", "threads"):
        if not isinstance(args[k], int) or args[k] < 1:
            raise ValueError(f"--{k.replace('_', '-')}: expected a positive whole number, got {args[k]!r}")
    parse_range(args["lengths"], "--lengths")
    parse_range(args["tempo"], "--tempo", float)
    augmentations(args)


def _prepare_run(out, resume, force, given, args, data):
    """``(args, checkpoint or None)``: the run's arguments (a resumed run's own, see
    :func:`_resume_args`), after refusing an ``out`` that is a file or holds an input
    (``data``, ``--init``: the run writes and, with ``force``, clears its files there), and
    an existing run without ``resume`` / ``force``."""
    paths.check_out_folder(out)
    paths.check_not_inside(out, [("--data", data), ("--init", given.get("init"))])
    last_path, best_path, log_path = (os.path.join(out, n) for n in ("last.pt", "best.pt", "log.jsonl"))
    if resume:
        if not os.path.exists(last_path):
            raise FileNotFoundError(f"{last_path}: no checkpoint to resume (--resume)")
        ckpt = load_checkpoint(last_path)
        return _resume_args(ckpt, args, given, last_path), ckpt
    if os.path.isdir(out) and any(os.path.exists(p) for p in (last_path, best_path, log_path)) and not force:
        raise ValueError(f"{out}: already holds a run (last.pt, best.pt or log.jsonl); use --resume to continue it "
                         "or --force to start over")
    return args, None


def _init_args(init, given):
    """``(args, weights)`` of a fine-tune from the checkpoint ``init`` (``--init``): its
    settings with the options ``given`` now, and its model's weights."""
    if not os.path.exists(init):
        raise FileNotFoundError(f"--init {init}: no such checkpoint")
    ckpt = ckpt_mod.from_weight_file(init) if str(init).endswith(".npz") else load_checkpoint(init)
    args = dict(default_args(), **ckpt["args"])
    args.update(given)  # args["init"] included
    for k in ("max_minutes", "max_steps"):
        args[k] = given.get(k)
    config = ckpt["model_config"]
    if ckpt["kind"] == "qtg" and args["hidden"] != config["hidden"]:  # --hidden H: grow the network first
        if args["hidden"] < config["hidden"]:
            raise ValueError(f"--init {init}: its model has {config['hidden']} hidden units; --hidden "
                             f"{args['hidden']} would narrow it (only widening keeps what it learnt)")
        ckpt = dict(ckpt, model=widen_hidden(ckpt["model"], args["hidden"], args["seed"]),
                    model_config=dict(config, hidden=args["hidden"]))
    return args, ckpt


def _settle(data, out, resume, force, overrides):
    """``(args, checkpoint, init, started)``: the run's arguments, checked (the defaults,
    ``overrides`` (None: the default), a resumed run's own, an ``--init`` checkpoint's), the
    checkpoint it resumes (or None), the weights it starts from (or None) and the record of
    where it started. Refuses what :func:`train` cannot run before anything is read or written
    but the checkpoints named."""
    args = default_args()
    unknown = set(overrides) - set(args)
    if unknown:
        raise ValueError(f"unknown training options: {sorted(unknown)}")
    given = {k: v for k, v in overrides.items() if v is not None}
    args.update(given)
    args, ckpt = _prepare_run(out, resume, force, given, args, data)
    init, started = None, (ckpt or {}).get("init")
    if ckpt is None and given.get("init"):
        args, init = _init_args(given["init"], given)
        if init["model_config"].get("gate"):  # a trained model has no gate: calibrate fits it after
            raise ValueError(f"--init {args['init']}: a calibrated checkpoint (its safety gate on); fine-tune the "
                             "checkpoint it was calibrated from, then calibrate the result again")
        started = {"checkpoint": args["init"], "epoch": init["epoch"], "global_step": init["global_step"]}
        if init.get("weights_sha256"):  # a weight file: name its content, not only its path
            started["weights_sha256"] = init["weights_sha256"]
    _check_args(args)
    return args, ckpt, init, started


def _load_data(data, args):
    """``(dataset, windows)``: the cache ``data`` and its train split's window count,
    refused when that is none."""
    ds = dataset_mod.load(data)
    n_train = count_windows(ds, "train", args["stride"])
    if n_train == 0:
        raise ValueError(f"{data}: no training windows (split 'train' is empty or its clips are too short)")
    return ds, n_train


def check_run(data, out, resume=False, force=False, processes=1, **overrides):
    """What :func:`train` refuses before its first step, without training or writing
    anything: the options, ``out``, the checkpoints named, the cache ``data``, a batch that
    ``processes`` cannot share equally. ``qtg train --nproc N`` calls it so that a bad option
    is one error at once, not one from the N processes it would start."""
    args, _, _, _ = _settle(data, os.fspath(out), resume, force, overrides)
    distributed.World(0, processes).share(args["batch"])
    _load_data(data, args)


def train(data, out, resume=False, force=False, **overrides):
    """Train a model; returns the path of the best checkpoint. See the module docstring.

    In a distributed run (the ``torchrun`` variables, :mod:`qtg_export.distributed`)
    every process calls this with the same arguments: ``batch`` is the global batch, of
    which each rank cuts and trains on its share; rank 0 alone validates and writes."""
    out = os.fspath(out)
    last_path, best_path, log_path = (os.path.join(out, n) for n in ("last.pt", "best.pt", "log.jsonl"))
    world = distributed.from_environment()
    args, ckpt, init, started = _settle(data, out, resume, force, overrides)
    part = world.share(args["batch"])
    device = torch_device(args["device"])
    if device.type == "cuda" and world.size > 1:
        if world.local_rank >= torch.cuda.device_count():
            raise ValueError(f"--device cuda: process {world.rank} (local rank {world.local_rank}) has no GPU of its "
                             f"own; this machine has {torch.cuda.device_count()}: start at most that many per machine")
        device = torch.device("cuda", world.local_rank)
        torch.cuda.set_device(device)
    lo_len, hi_len = parse_range(args["lengths"], "--lengths")
    torch.set_num_threads(int(args["threads"]))
    torch.manual_seed(args["seed"])

    ds, n_train = _load_data(data, args)
    sampler = Sampler(ds, "train", args)
    validation = Validation(ds, args) if world.main else None

    model = _on_device(build(args["model"], **model_kwargs(args, ds)), device)
    opt = torch.optim.Adam(model.parameters(), lr=args["lr"], betas=(args["beta1"], args["beta2"]),
                           weight_decay=args["weight_decay"])
    rng = np.random.default_rng(args["seed"])  # the one stream every rank draws the global batch from
    epoch, step_in_epoch, global_step, best = 0, 0, 0, float("inf")
    if ckpt is not None:
        if ckpt["model_config"] != model.config:
            raise ValueError(f"{last_path}: its model ({ckpt['model_config']}) does not fit the data in {data} "
                             f"({model.config}): resume on the cache it was trained on")
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        epoch, step_in_epoch, global_step, best = ckpt["epoch"], ckpt["step_in_epoch"], ckpt["global_step"], ckpt["best"]
        rng.bit_generator.state = ckpt["rng_state"]
        torch.set_rng_state(ckpt["torch_rng"])
    elif init is not None:
        if init["model_config"] != model.config:
            raise ValueError(f"--init: the model of {args['init']} ({init['model_config']}) does not fit the data in "
                             f"{data} ({model.config}): fine-tune on the cache it was trained on")
        ckpt_mod.load_weights(model, init["model"], args["init"])
    distributed.init(world, device)
    net = model
    if world.size > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None,
                                      forward_sync_buffers=False)
    losses = Losses(net, ds.parents, args)
    stats = {"root_mean": ds.root_mean.tolist(), "root_std": ds.root_std.tolist()}
    if world.main:
        os.makedirs(out, exist_ok=True)
        if force and ckpt is None:  # starting over: the old run's files go (its log is not appended to)
            for path in (last_path, best_path, log_path):
                if os.path.exists(path):
                    os.unlink(path)

    def checkpoint(path):
        if not world.main:
            return
        ckpt_mod.save({
            "version": CHECKPOINT_VERSION, "kind": args["model"], "model_config": model.config,
            "model": {k: v.cpu() for k, v in model.state_dict().items()}, "optimizer": opt.state_dict(), "args": args,
            "epoch": epoch, "step_in_epoch": step_in_epoch, "global_step": global_step, "best": best,
            "best_metric": "mean over val and held-out kinds, lengths 10/30/60 and kinds of MPJPE / interpolation's",
            "rng_state": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "stats": stats,
            "skeleton": {"names": ds.joint_names, "parents": ds.parents.tolist(), "offsets": ds.offsets.tolist()},
            "fps": ds.fps, "data": os.path.basename(str(data)), "license": ds.license, "attribution": ds.attribution,
            "holdout_kinds": list(ds.holdout_kinds), "world_size": world.size,
            **({"init": started} if started else {}),
        }, path)

    steps_per_epoch = int(np.ceil(n_train / args["batch"]))
    bar = None
    if args["progress"] and world.main:
        from tqdm import tqdm
        bar = tqdm(total=args["epochs"], initial=epoch, desc=f"train {args['model']}", unit="epoch")
    t_start = time.perf_counter()
    t_steps, steps_done = 0.0, 0  # time in training steps this sitting, for the windows per second
    stop = False
    with _Interrupt() as interrupt:
        while epoch < args["epochs"] and not stop:
            model.train()
            sums, n = {}, 0
            lr = learning_rate(args, epoch)
            for group in opt.param_groups:
                group["lr"] = lr
            while step_in_epoch < steps_per_epoch:
                t0 = time.perf_counter()
                length = int(rng.integers(lo_len, hi_len + 1))
                windows, offsets = sampler.sample(rng, length, args["batch"], part)
                loss, terms = losses(torch.as_tensor(windows, device=device), offsets)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                terms["loss"] = float(loss.detach())
                terms = distributed.mean(world, terms, device)
                t_steps += time.perf_counter() - t0
                steps_done += 1
                step_in_epoch += 1
                global_step += 1
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v
                n += 1
                out_of_time = args["max_minutes"] and (time.perf_counter() - t_start) > 60 * args["max_minutes"]
                limit = args["max_steps"] and global_step >= args["max_steps"]
                if distributed.any_true(world, limit or out_of_time or interrupt.signal, device):
                    stop = True
                    break
            if step_in_epoch >= steps_per_epoch:
                epoch += 1
                step_in_epoch = 0
                if world.main:
                    model.eval()
                    score, record = validation(model)
                    record = {"epoch": epoch, "step": global_step, "lr": lr,
                              **{k: v / max(n, 1) for k, v in sums.items()}, "score": round(score, 5), **record,
                              "seconds": round(time.perf_counter() - t_start, 1), "world_size": world.size}
                    with open(log_path, "a") as f:
                        f.write(json.dumps(record) + "\n")
                    if score < best:
                        best = score
                        checkpoint(best_path)
                    if bar is not None:
                        bar.set_postfix(loss=f"{record['loss']:.4f}", score=f"{score:.3f}")
                        bar.update(1)
            checkpoint(last_path)
    if bar is not None:
        bar.close()
    if world.main and not os.path.exists(best_path):
        checkpoint(best_path)
    distributed.finish(world)
    if world.main and steps_done:
        print(f"trained {steps_done} steps in {t_steps:.1f} s: {steps_done * args['batch'] / t_steps:.0f} windows/s "
              f"({world.size} process{'es' if world.size > 1 else ''} x {args['threads']} thread"
              f"{'s' if args['threads'] > 1 else ''}, batch {args['batch']}, {device.type})")
    if world.main and interrupt.signal:
        print(f"stopped by signal {interrupt.signal}: checkpoint {last_path} (epoch {epoch}, step {step_in_epoch} of "
              f"{steps_per_epoch}); continue with --resume")
    return best_path
