"""The safety gate's calibration (``qtg calibrate``): fit the gate of a trained QTG on motion it was not trained on.

    qtg calibrate runs/final/best.pt --data cache/both.npz --out runs/final/gated.pt

The gate (:mod:`qtg_runtime.form`) scales the network's whole correction of the classical
blend by ``g = sigmoid(w . f + b)``, from seven cheap features ``f`` of the context and
of the correction itself. Training never sees it; this command fits its eight numbers,
with the network frozen, on the windows of the *held-out kinds* (the ``holdout`` split:
kinds the model never trained on) and of the val split (kinds it trained on, clips it
did not), at lengths 5 to 60. So the gate learns when a correction looks like the ones
that hurt on unseen motion, and to leave the model alone where it helps.

Loss, per window: the gated transition's mean per-joint position error over
interpolation's on the same window (so every kind counts alike, whatever its scale),
plus ``worse_weight`` (default 1) times the same ratio's excess over 1 (being worse than
interpolation costs twice; ``--worse-weight`` buys fewer worse windows with accuracy), plus
``count_weight`` (default 0) times a smooth count of the windows worse at all
(``sigmoid((ratio - 1) / COUNT_WIDTH)``: a near tie costs as much as a clear loss, as the
"windows worse" figures count them).

``--hard`` instead makes the hard gate the issue compared against: 0 (the blend) where
the context's latent novelty is above its 99th percentile on the training windows, 1
elsewhere (a steep sigmoid on that one feature). Both write a checkpoint that
``qtg export`` turns into a weight file with the gate on.
"""

import os
import time

import numpy as np
import torch

from qtg_runtime import form, skeleton, space

from . import augment
from . import checkpoint as ckpt_mod
from . import dataset as dataset_mod
from .model import global_positions, interpolation_line, normalize_quats
from .train import default_args, interpolate_pose, joint_errors, split_context

LENGTHS = (5, 10, 20, 30, 45, 60)
HARD_SLOPE = 50.0
HARD_PERCENTILE = 99.0
POSTURE_DEG = default_args()["posture_deg"]  # the posture-offset cases' largest offset of a joint: training's default
TRANSFORMS = {None: "", "reverse": "reversed", "posture": "with posture offsets"}  # Cases' transforms: split name suffixes
COUNT_WIDTH = 0.05  # the smooth count's step: a window 5% worse than interpolation counts 0.73, 5% better 0.27


def code_statistics(model, ds, rng, windows=4096, lengths=(10, 30, 60)):
    """Mean and std ``(L,)`` of the encoder's codes of the 4 context frames of training windows."""
    codes = []
    for n in lengths:
        index = ds.window_index("train", 1, n)
        pick = index[rng.choice(len(index), size=min(len(index), windows // len(lengths)), replace=False)]
        w = torch.as_tensor(ds.windows(index=pick, length=n))
        past, _, target = split_context(w)
        with torch.no_grad():
            codes.append(model.encoder(model.norm(torch.cat([past, target], dim=1))).reshape(-1, model.config["latent"]))
    codes = torch.cat(codes)
    return codes.mean(0), codes.std(0).clamp_min(1e-4)


class Cases:
    """Calibration windows of one length: everything the gated output needs that does not
    depend on the gate (context, correction, blend), the truth, and interpolation's error."""

    def __init__(self, model, ds, split, n, stride, max_windows, rng, transform=None):
        if transform not in TRANSFORMS:
            raise ValueError(f"calibration windows: transform {transform!r}, expected one of {list(TRANSFORMS)}")
        index = ds.window_index(split, stride, n)
        if len(index) > max_windows:
            index = index[np.sort(rng.choice(len(index), size=max_windows, replace=False))]
        self.n, self.kinds = n, np.array([ds.kinds[i] for i in index[:, 0]])
        self.split = f"{split} {TRANSFORMS[transform]}" if transform else split
        if transform == "reverse":  # the windows played backwards, then put in model space
            pos, rot, _, _ = space.relativise(*augment.reverse(*ds.world_windows(index, n)))
            w = space.pack(pos, rot).astype(np.float32)
        elif transform == "posture":  # a posture offset on about a quarter of each window's joints
            pos, rot = ds.world_windows(index, n)
            offsets, before = augment.random_posture(rng, len(index), rot.shape[-2], 1.0, np.deg2rad(POSTURE_DEG), skeleton.UP)
            pos, rot, _, _ = space.relativise(pos, augment.posture(rot, offsets, before))
            w = space.pack(pos, rot).astype(np.float32)
        else:
            w = ds.windows(index=index, length=n)
        self.offsets = torch.as_tensor(ds.clip_offsets[index[:, 0]], dtype=torch.float32)[:, None]
        past, truth, target = split_context(torch.as_tensor(w))
        self.truth = truth
        with torch.no_grad():
            context = model.norm(torch.cat([past, target], dim=1))
            codes = model.encoder(context)
            self.correction = model.decoder(model.latents(codes, n))  # before the seam window
            self.window = model.window(n)[:, None]
            self.line = interpolation_line(context, n)
            self.blend = torch.einsum("tk,bkd->btd", model.blend(n), context)
            self.context, self.codes = context, codes
        p, t = past.double().numpy(), target.double().numpy()
        self.interp = torch.as_tensor(joint_errors(interpolate_pose(p, t, n), truth.double().numpy(), ds.clip_offsets[index[:, 0]],
                                                   [int(x) for x in ds.parents]), dtype=torch.float32)

    def __len__(self):
        return len(self.kinds)


def gated_joint_errors(model, cases, parents, gate=None):
    """``(N, n, J)`` per-window, frame and joint position errors (cm) of the gated
    transitions; ``gate`` ``(N,)``, or ``(N, D)`` (one weight per pose channel), or None
    (ungated). A gate of 0 is interpolation (the line)."""
    g = torch.ones(len(cases.truth)) if gate is None else gate
    g = g[:, None, None] if g.dim() == 1 else g[:, None, :]
    y = cases.line + g * (cases.blend + cases.window * cases.correction - cases.line)
    pred = normalize_quats(model.norm.inverse(y))
    gp = global_positions(pred, cases.offsets, parents)
    gt = global_positions(cases.truth, cases.offsets, parents)
    return (gp - gt).norm(dim=-1)


def gated_error(model, cases, parents, gate=None):
    """``(N,)`` per-window MPJPE (cm) of the gated transitions (:func:`gated_joint_errors`)."""
    return gated_joint_errors(model, cases, parents, gate).mean(dim=(1, 2))


def features_of(model, cases):
    """The gate's inputs ``(N, F)`` of the calibration windows ``cases`` (``model.gate_features``)."""
    return model.gate_features(cases.context, cases.correction, cases.codes, cases.n)


def gate_of(model, cases, weight, bias):
    feats = features_of(model, cases)
    return torch.sigmoid(feats @ weight + bias), feats


def loss_of(errors, interp, worse_weight=1.0, count_weight=0.0):
    """The calibration loss of per-window errors ``(N,)`` against interpolation's."""
    ratio = errors / interp.clamp_min(1e-3)
    loss = ratio.mean() + worse_weight * torch.relu(ratio - 1.0).mean()
    if count_weight:
        loss = loss + count_weight * torch.sigmoid((ratio - 1.0) / COUNT_WIDTH).mean()
    return loss


def fit_gate(model, sets, features, parents, steps=300, worse_weight=1.0, count_weight=0.0, progress=False,
             gate=None, loss=None):
    """The gate's weight ``(F,)`` and bias ``(1,)`` that minimise :func:`loss_of` over the
    calibration ``sets`` (each set's windows alike, plus 1e-3 times the squared weights),
    by ``steps`` Adam steps from the ungated model (weight 0, bias 4: a gate near 1):
    ``(weight, bias, history)``, ``history`` the loss every 25 steps. ``features``: each
    set's gate inputs ``(N, ..., F)``; ``gate(f, weight, bias)`` maps them to what
    :func:`gated_joint_errors` takes (default ``sigmoid(f @ weight + bias)``, one weight per
    window); ``loss(errors (N,), cases)`` replaces :func:`loss_of` (its weights then unused)."""
    gate = gate or (lambda f, w, b: torch.sigmoid(f @ w + b))
    loss = loss or (lambda errors, cases: loss_of(errors, cases.interp, worse_weight, count_weight))
    weight = torch.zeros(features[0].shape[-1], requires_grad=True)
    bias = torch.tensor([4.0], requires_grad=True)
    opt = torch.optim.Adam([weight, bias], lr=0.05)
    history = []
    bar = range(steps)
    if progress:
        from tqdm import tqdm
        bar = tqdm(bar, desc="calibrating the gate", unit="step")
    for step in bar:
        total = 0.0
        for cases, f in zip(sets, features):
            errors = gated_error(model, cases, parents, gate(f, weight, bias))
            total = total + loss(errors, cases) / len(sets)
        total = total + 1e-3 * (weight ** 2).sum()
        opt.zero_grad()
        total.backward()
        opt.step()
        if step % 25 == 0 or step == steps - 1:
            history.append((step, round(float(total.detach()), 5)))
    return weight.detach(), bias.detach(), history


def summarise(model, sets, parents, weight=None, bias=None):
    """Per (split, kind): MPJPE ungated and gated, interpolation's, share of windows worse
    than interpolation gated (``worse``) and ungated (``ungated_worse``)."""
    rows = {}
    for cases in sets:
        g = gate_of(model, cases, weight, bias)[0] if weight is not None else None
        with torch.no_grad():
            e0 = gated_error(model, cases, parents).numpy()
            e1 = gated_error(model, cases, parents, g).numpy() if g is not None else e0
        interp = cases.interp.numpy()
        for k in np.unique(cases.kinds):
            sel = cases.kinds == k
            r = rows.setdefault(f"{cases.split}/{k}", dict(windows=0, ungated=0.0, gated=0.0, interpolation=0.0, worse=0,
                                                              ungated_worse=0, gate=0.0))
            r["windows"] += int(sel.sum())
            r["ungated"] += float(e0[sel].sum())
            r["gated"] += float(e1[sel].sum())
            r["interpolation"] += float(interp[sel].sum())
            r["worse"] += int((e1[sel] > interp[sel]).sum())
            r["ungated_worse"] += int((e0[sel] > interp[sel]).sum())
            r["gate"] += float(g.detach().numpy()[sel].sum()) if g is not None else float(sel.sum())
    for r in rows.values():
        n = r["windows"]
        for key in ("ungated", "gated", "interpolation", "gate"):
            r[key] = round(r[key] / n, 4)
        for key in ("worse", "ungated_worse"):
            r[key] = round(r[key] / n, 4)
    return rows


def calibration_sets(model, ds, rng, splits=(("holdout", None), ("val", None)), stride=10, max_windows=400):
    """The calibration windows: the model's code statistics set from the training windows
    (:func:`code_statistics`, into ``model.code_mean`` and ``code_std``), then a :class:`Cases`
    per ``(split, transform)`` of ``splits`` and length of :data:`LENGTHS` that has windows,
    drawn from ``rng`` in that order."""
    mean, std = code_statistics(model, ds, rng)
    model.code_mean.copy_(mean)
    model.code_std.copy_(std)
    return [Cases(model, ds, split, n, stride, max_windows, rng, transform) for split, transform in splits
            for n in LENGTHS if len(ds.window_index(split, stride, n))]


def calibrate(checkpoint_path, data, out, hard=False, steps=300, max_windows=400, stride=10, seed=0, progress=True,
              worse_weight=1.0, count_weight=0.0, reversed_holdout=False, posture_holdout=False):
    """Fit the gate (see the module docstring); writes the checkpoint ``out`` with the gate
    on and returns its ``calibration`` summary. ``reversed_holdout``: the held-out kinds'
    windows played backwards are calibrated on too (the split ``holdout reversed``): more
    motion the network never saw, of another kind than its held-out clips.
    ``posture_holdout``: so are the held-out windows with posture offsets (the split
    ``holdout with posture offsets``; :func:`qtg_export.augment.random_posture`, up to
    :data:`POSTURE_DEG`): poses the capture never made."""
    t0 = time.perf_counter()
    ckpt = ckpt_mod.load(checkpoint_path, kind="qtg")
    model = ckpt_mod.build_model(ckpt, checkpoint_path)
    ds = dataset_mod.load(data)
    if list(ds.joint_names) != list(ckpt["skeleton"]["names"]):
        raise ValueError(f"{data}: its joints are not the model's ({checkpoint_path})")
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    parents = [int(p) for p in ds.parents]
    splits = ([("holdout", None), ("val", None)] + ([("holdout", "reverse")] if reversed_holdout else [])
              + ([("holdout", "posture")] if posture_holdout else []))
    sets = calibration_sets(model, ds, rng, splits, stride, max_windows)
    if not any(s.split == "holdout" for s in sets):
        raise ValueError(f"{data}: no windows of held-out kinds (holdout split) to calibrate on; "
                         "prepare the cache with --holdout-kinds")
    F = len(form.GATE_FEATURES)
    if hard:
        novelty = form.GATE_FEATURES.index("novelty")
        train_sets = [Cases(model, ds, "train", n, stride, max_windows, rng) for n in (10, 30, 60)]
        with torch.no_grad():
            feats = torch.cat([features_of(model, c) for c in train_sets])
        threshold = float(np.percentile(feats[:, novelty].numpy(), HARD_PERCENTILE))
        weight = torch.zeros(F)
        weight[novelty] = -HARD_SLOPE
        bias = torch.tensor([HARD_SLOPE * threshold])
        history = []
    else:
        with torch.no_grad():
            features = [features_of(model, c) for c in sets]
        weight, bias, history = fit_gate(model, sets, features, parents, steps, worse_weight, count_weight, progress)
    with torch.no_grad():
        model.gate_weight.copy_(weight)
        model.gate_bias.copy_(bias.reshape(1))
    summary = summarise(model, sets, parents, weight, bias)
    calibration = dict(kind="hard" if hard else "soft", features=list(form.GATE_FEATURES),
                       weight=[round(float(x), 6) for x in weight], bias=round(float(bias.reshape(-1)[0]), 6),
                       data=os.path.basename(os.fspath(data)), splits=sorted({s.split for s in sets}), lengths=list(LENGTHS),
                       holdout_kinds=list(ds.holdout_kinds), windows=int(sum(len(s) for s in sets)),
                       history=history, per_kind=summary, seconds=round(time.perf_counter() - t0, 1),
                       worse_weight=float(worse_weight), count_weight=float(count_weight))
    if hard:
        calibration.update(percentile=HARD_PERCENTILE, slope=HARD_SLOPE)
    config = dict(model.config, gate=True)
    state = {k: v for k, v in model.state_dict().items()}
    new = dict(ckpt, model_config=config, model=state, calibration=calibration)
    os.makedirs(os.path.dirname(os.path.abspath(os.fspath(out))), exist_ok=True)
    ckpt_mod.save(new, out)
    return calibration


