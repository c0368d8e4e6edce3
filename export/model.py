"""The transition models in PyTorch: QTG (the paper's, and our correction form) and RTN.

Both map the context of a transition, ``past`` ``(B, 2, D)`` and ``target``
``(B, 2, D)`` pose vectors in model space (:mod:`qtg_runtime.space`; root
translation in cm, then one (w, x, y, z) quaternion per joint), to the ``T``
frames in between, ``(B, T, D)``, with unit quaternions. Normalisation of the
root translation happens inside the model, so what goes in and out is plain
model space, exactly what the ONNX graph and the NumPy runtime take.

QTG, one step (the paper's Fig. 2): the latent velocity ``z_t - z_{t-1}`` and the
latent offset to the target ``z_target - z_t`` (with the target's latent velocity
and the fraction of the transition still to go) enter a GRU cell; a dense layer
turns its state into the latent velocity of this step, which a residual
connection adds to ``z_t`` to give ``z_{t+1}``.

Feedback choice: we feed back the *latent* pose ``z_{t+1}``, not the decoded and
re-encoded pose. The text allows both; the latent reading removes the encoder
and decoder from the recurrence, so a runtime runs only the GRU step inside the
loop and decodes all ``T`` frames with one matrix product after it, and the
recurrence folds into one matrix product per step (see :mod:`qtg_runtime.model`).

Output form (``base``):
- ``"none"``: the paper's form, the pose is ``decode(z_t)``.
- ``"hermite"`` (shipped): the decoder outputs a correction added to a classical
  blend of the context, the cubic Hermite curve from the last past frame to the
  first target frame whose end tangents are the past and the target velocities.
  The decoder's last layer starts at zero, so an untrained model *is* that blend,
  which meets both seams with the context's own velocity (no jitter at the
  start), and training learns only what to add.
- ``"lerp"``: the same with straight linear interpolation as the blend.

Seam window (``window="sine"``): the correction of frame ``t`` is scaled by
``sin(pi t / (T + 1))``, small next to the seams and 1 in the middle, so that by
default the first and last generated frames stay on the blend, which continues
the context's velocity; the network can still learn to correct them.
"""

import numpy as np
import torch
from torch import nn

from qtg_runtime import form, validate


def interpolation_line(context, n):
    """:func:`qtg_runtime.form.interpolation_line` on tensors: ``(B, 4, D)`` -> ``(B, n, D)``."""
    a, b = context[:, 1], context[:, 2]
    B = a.shape[0]
    s = torch.arange(1, n + 1, dtype=context.dtype).reshape(1, n, 1) / (n + 1)
    qa, qb = a[:, 3:].reshape(B, 1, -1, 4), b[:, 3:].reshape(B, 1, -1, 4)
    theta = torch.acos((qa * qb).sum(-1).clamp(-1.0, 1.0))
    sin = torch.sin(theta)
    near = sin < 1e-6
    sin = torch.where(near, torch.ones_like(sin), sin)
    s_j = s.expand(B, n, theta.shape[-1])  # (B, n, J)
    wa = torch.where(near, 1.0 - s_j, torch.sin((1.0 - s_j) * theta) / sin)
    wb = torch.where(near, s_j, torch.sin(s_j * theta) / sin)
    q = wa[..., None] * qa + wb[..., None] * qb
    root = a[:, None, :3] * (1.0 - s) + b[:, None, :3] * s
    return torch.cat([root, q.reshape(B, n, -1)], dim=-1)


def normalize_quats(pose):
    """Pose vectors ``(..., D)`` with each joint's quaternion scaled to unit length."""
    root, q = pose[..., :3], pose[..., 3:]
    q = q.reshape(q.shape[:-1] + (-1, 4))
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.cat([root, q.flatten(-2)], dim=-1)


class Normalizer(nn.Module):
    """z-normalisation of the root translation (the first 3 values of a pose)."""

    def __init__(self, pose_size, root_mean=None, root_std=None):
        super().__init__()
        mean = torch.zeros(pose_size)
        std = torch.ones(pose_size)
        if root_mean is not None:
            mean[:3] = torch.as_tensor(np.asarray(root_mean, np.float32))
            std[:3] = torch.as_tensor(np.asarray(root_std, np.float32))
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)

    def forward(self, x):
        return (x - self.mean) / self.std

    def inverse(self, x):
        return x * self.std + self.mean


def mlp(sizes, last_zero=False):
    """Dense layers with LeakyReLU between them and a linear output."""
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.LeakyReLU(0.2))
    if last_zero:
        nn.init.zeros_(layers[-1].weight)
        nn.init.zeros_(layers[-1].bias)
    return nn.Sequential(*layers)


class QTG(nn.Module):
    """The Quaternion Transition Generator; see the module docstring.

    ``transition`` is the default length; ``forward(past, target, length=N)`` makes any
    ``N >= 1``. The time input is :func:`qtg_runtime.form.time_to_arrival` with
    ``time_scale`` (default: ``transition``). ``gate=True`` applies the safety gate
    (:mod:`qtg_runtime.form`) with the buffers ``gate_weight``, ``gate_bias``,
    ``code_mean``, ``code_std``, which ``qtg_export.calibrate`` fits."""

    kind = "qtg"

    def __init__(self, pose_size, latent=48, hidden=192, gru=48, base="hermite", transition=30,
                 root_mean=None, root_std=None, window="none", time_scale=None, gate=False):
        super().__init__()
        time_scale = int(time_scale or transition)
        self.config = dict(pose_size=pose_size, latent=latent, hidden=hidden, gru=gru, base=base, transition=transition,
                           window=window, time_scale=time_scale, gate=bool(gate))
        self.transition = transition
        self.time_scale = time_scale
        self.base = base
        self.window_kind = window
        self.use_gate = bool(gate)
        self.norm = Normalizer(pose_size, root_mean, root_std)
        self.encoder = mlp([pose_size, hidden, latent])
        self.decoder = mlp([latent, hidden, pose_size], last_zero=base != "none")
        self.gru = nn.GRUCell(3 * latent + 1, gru)
        self.out = nn.Linear(gru, latent)
        self.register_buffer("gate_weight", torch.zeros(len(form.GATE_FEATURES)))
        self.register_buffer("gate_bias", torch.zeros(1))
        self.register_buffer("code_mean", torch.zeros(latent))
        self.register_buffer("code_std", torch.ones(latent))
        self._constants = {}

    def blend(self, n, kind=None):
        """``(n, 4)`` blend weights (:func:`qtg_runtime.form.blend_matrix`) of the model's
        base blend, or of ``kind``."""
        kind = kind or self.base
        return self._constant("blend-" + kind, n, form.blend_matrix(kind, n))

    def window(self, n):
        """``(n,)`` seam window (:func:`qtg_runtime.form.seam_window`)."""
        return self._constant("window", n, form.seam_window(self.window_kind, n))

    def _constant(self, name, n, value):
        """A float32 tensor made once per length and kept (tracing for ONNX then sees a
        constant, not a tensor made inside the graph)."""
        key = (name, n)
        if key not in self._constants:
            self._constants[key] = torch.from_numpy(np.asarray(value, np.float32))
        return self._constants[key]

    def latents(self, codes, n):
        """Latent trajectory ``(B, n, L)`` from the context's codes ``(B, 4, L)``."""
        z_prev, z, z_target, z_target1 = codes.unbind(1)
        target_vel = z_target1 - z_target
        h = codes.new_zeros(codes.shape[0], self.gru.hidden_size)
        zs = []
        for tau in form.time_to_arrival(n, self.time_scale):
            x = torch.cat([z - z_prev, z_target - z, target_vel, codes.new_full((codes.shape[0], 1), float(tau))], dim=-1)
            h = self.gru(x, h)
            z_prev, z = z, z + self.out(h)
            zs.append(z)
        return torch.stack(zs, dim=1)

    def gate_features(self, context, correction, codes, n):
        """``(B, 7)`` gate inputs: :func:`qtg_runtime.form.gate_features` on normalised
        tensors (context ``(B, 4, D)``, correction ``(B, n, D)``, codes ``(B, 4, L)``)."""
        def log_rms(x, dims):
            return 0.5 * torch.log((x * x).mean(dim=dims) + form.GATE_EPS)

        vel = torch.cat([context[:, 1:2] - context[:, :1], context[:, 3:] - context[:, 2:3]], dim=1)
        gap = context[:, 2] - context[:, 1]
        zs = (codes - self.code_mean) / self.code_std
        length = context.new_full((context.shape[0],), float(np.log(n / self.time_scale)))
        return torch.stack([log_rms(correction[..., 3:], (1, 2)), log_rms(correction[..., :3], (1, 2)),
                            log_rms(vel[..., 3:], (1, 2)), log_rms(vel[..., :3], (1, 2)), log_rms(gap[..., 3:], (1,)),
                            0.5 * torch.log((zs * zs).mean(dim=(1, 2)) + form.GATE_EPS), length], dim=1)

    def forward(self, past, target, length=None, return_confidence=False):
        """``(B, 2, D)``, ``(B, 2, D)`` model-space context -> ``(B, n, D)`` transition
        (``n = length``, default ``transition``); with ``return_confidence`` also the
        gate ``(B,)`` (ones without a gate)."""
        n = self.transition if length is None else validate.check_length(length)
        context = self.norm(torch.cat([past, target], dim=1))  # (B, 4, D)
        codes = self.encoder(context)
        y = self.decoder(self.latents(codes, n))
        g = context.new_ones(context.shape[0])
        if self.base != "none" and self.use_gate:
            # The gate scales all the model adds to interpolation (the correction, and the
            # blend's own departure from interpolation): qtg_runtime.form.
            g = torch.sigmoid(self.gate_features(context, y, codes, n) @ self.gate_weight + self.gate_bias)
            line = interpolation_line(context, n)
            y = y * self.window(n)[:, None] + torch.einsum("tk,bkd->btd", self.blend(n), context)
            y = line + g[:, None, None] * (y - line)
        elif self.base != "none":
            y = y * self.window(n)[:, None] + torch.einsum("tk,bkd->btd", self.blend(n), context)
        out = normalize_quats(self.norm.inverse(y))
        return (out, g) if return_confidence else out

    def reconstruct(self, poses):
        """Auto-encoder reconstruction of normalised poses (used by the paper form)."""
        return self.decoder(self.encoder(poses))


class RTN(nn.Module):
    """Recurrent Transition Network (Harvey & Pal 2018), the peer, on the same pose vectors.

    Frame encoder (512), offset and target encoders (128 each), one LSTM layer (512)
    whose state is set by running it once on the first past frame, and a decoder
    (256, 128) whose output is added to the previous frame."""

    kind = "rtn"

    def __init__(self, pose_size, frame=512, small=128, lstm=512, decoder=(256, 128), transition=30,
                 root_mean=None, root_std=None):
        super().__init__()
        self.config = dict(pose_size=pose_size, frame=frame, small=small, lstm=lstm, decoder=list(decoder), transition=transition)
        self.transition = transition
        self.norm = Normalizer(pose_size, root_mean, root_std)
        self.frame_enc = mlp([pose_size, frame]).append(nn.LeakyReLU(0.2))
        self.offset_enc = mlp([pose_size, small]).append(nn.LeakyReLU(0.2))
        self.target_enc = mlp([pose_size, small]).append(nn.LeakyReLU(0.2))
        self.lstm = nn.LSTMCell(frame + 2 * small, lstm)
        self.decoder = mlp([lstm, *decoder, pose_size])

    def forward(self, past, target, length=None):
        n = self.transition if length is None else validate.check_length(length)
        p, g = self.norm(past), self.norm(target)
        goal = g[:, 0]
        t_enc = self.target_enc(goal)

        def step(x, state):
            inp = torch.cat([self.frame_enc(x), self.offset_enc(goal - x), t_enc], dim=-1)
            return self.lstm(inp, state)

        state = step(p[:, 0], None)
        x = p[:, 1]
        out = []
        for _ in range(n):
            state = step(x, state)
            x = x + self.decoder(state[0])
            out.append(x)
        return normalize_quats(self.norm.inverse(torch.stack(out, dim=1)))


def build(kind, **kw):
    """A model by name: ``"qtg"`` or ``"rtn"``."""
    if kind == "qtg":
        return QTG(**kw)
    if kind == "rtn":
        return RTN(**kw)
    raise ValueError(f"unknown model {kind!r}: use 'qtg' or 'rtn'")


def widen_hidden(state, hidden, seed=0):
    """A QTG state dict with its encoder's and decoder's hidden layers widened to
    ``hidden`` units, computing the same function: each new unit gets the incoming
    weights and bias a fresh layer would (``nn.Linear``'s initialisation, from ``seed``)
    and zero outgoing weights, so the model's outputs do not change until training
    moves them (Net2Net's idea, with zeros instead of copies). ``state``: the
    ``encoder.*`` and ``decoder.*`` tensors of ``mlp([D, H, L])`` and ``mlp([L, H, D])``;
    the other entries are kept as they are."""
    old = state["encoder.0.weight"].shape[0]
    if hidden < old:
        raise ValueError(f"widen_hidden: the model has {old} hidden units; it can be widened, not narrowed to {hidden}")
    out = dict(state)
    with torch.random.fork_rng(devices=[]):  # the caller's random state is left as it was
        torch.manual_seed(seed)
        for net in ("encoder", "decoder"):
            fresh = nn.Linear(state[f"{net}.0.weight"].shape[1], hidden - old)
            out[f"{net}.0.weight"] = torch.cat([state[f"{net}.0.weight"], fresh.weight.detach()])
            out[f"{net}.0.bias"] = torch.cat([state[f"{net}.0.bias"], fresh.bias.detach()])
            w = state[f"{net}.2.weight"]
            out[f"{net}.2.weight"] = torch.cat([w, w.new_zeros(w.shape[0], hidden - old)], dim=1)
    return out


# --- differentiable forward kinematics for the position loss -------------------

def quat_mul(a, b):
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], dim=-1)


def quat_rotate(q, v):
    u, w = q[..., 1:], q[..., :1]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def global_positions(pose, offsets, parents):
    """Global joint positions ``(..., J, 3)`` of pose vectors ``(..., D)`` (torch);
    ``offsets`` ``(..., J, 3)`` tensor (one skeleton ``(J, 3)``, or one per window
    broadcasting against the pose's leading dimensions), ``parents`` a list of ints."""
    root = pose[..., :3]
    q = pose[..., 3:].reshape(pose.shape[:-1] + (-1, 4))
    g_rot, g_pos = [q[..., 0, :]], [root]
    for j in range(1, len(parents)):
        p = parents[j]
        g_pos.append(quat_rotate(g_rot[p], offsets[..., j, :].expand_as(root)) + g_pos[p])
        g_rot.append(quat_mul(g_rot[p], q[..., j, :]))
    return torch.stack(g_pos, dim=-2)
