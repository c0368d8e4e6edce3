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

from qtg_runtime.space import PAST, TARGET


def blend_matrix(kind, T):
    """``(T, 4)`` weights that make the classical blend from the 4 context frames
    ``[past0, past1, target0, target1]``: ``blend = W @ context``.

    Frame ``t = 1..T`` sits at ``s = t / (T + 1)`` between past1 (s = 0) and
    target0 (s = 1). ``hermite`` uses the cubic Hermite basis with tangents
    ``(past1 - past0) (T + 1)`` and ``(target1 - target0) (T + 1)``."""
    s = np.arange(1, T + 1) / (T + 1)
    W = np.zeros((T, 4))
    if kind == "lerp":
        W[:, 1], W[:, 2] = 1 - s, s
    elif kind == "hermite":
        h00 = 2 * s ** 3 - 3 * s ** 2 + 1
        h10 = s ** 3 - 2 * s ** 2 + s
        h01 = -2 * s ** 3 + 3 * s ** 2
        h11 = s ** 3 - s ** 2
        n = T + 1
        W[:, 0] = -h10 * n
        W[:, 1] = h00 + h10 * n
        W[:, 2] = h01 - h11 * n
        W[:, 3] = h11 * n
    elif kind != "none":
        raise ValueError(f"unknown blend {kind!r}: use 'hermite', 'lerp' or 'none'")
    return W


def seam_window(kind, T):
    """``(T,)`` scale of the correction per transition frame: ``"sine"`` or ``"none"`` (ones)."""
    if kind == "none":
        return np.ones(T)
    if kind == "sine":
        return np.sin(np.pi * np.arange(1, T + 1) / (T + 1))
    raise ValueError(f"unknown seam window {kind!r}: use 'sine' or 'none'")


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
    """The Quaternion Transition Generator; see the module docstring."""

    kind = "qtg"

    def __init__(self, pose_size, latent=48, hidden=192, gru=48, base="hermite", transition=30,
                 root_mean=None, root_std=None, window="none"):
        super().__init__()
        self.config = dict(pose_size=pose_size, latent=latent, hidden=hidden, gru=gru, base=base, transition=transition,
                           window=window)
        self.transition = transition
        self.base = base
        self.norm = Normalizer(pose_size, root_mean, root_std)
        self.encoder = mlp([pose_size, hidden, latent])
        self.decoder = mlp([latent, hidden, pose_size], last_zero=base != "none")
        self.gru = nn.GRUCell(3 * latent + 1, gru)
        self.out = nn.Linear(gru, latent)
        self.register_buffer("blend", torch.tensor(blend_matrix(base, transition), dtype=torch.float32))
        self.register_buffer("window", torch.tensor(seam_window(window, transition), dtype=torch.float32))

    def latents(self, past, target):
        """Latent trajectory ``(B, T, L)`` from normalised context ``(B, 2, D)`` each."""
        z_prev, z = self.encoder(past).unbind(1)
        z_target, z_target1 = self.encoder(target).unbind(1)
        target_vel = z_target1 - z_target
        h = past.new_zeros(past.shape[0], self.gru.hidden_size)
        zs = []
        for t in range(self.transition):
            tau = past.new_full((past.shape[0], 1), 1.0 - t / self.transition)
            x = torch.cat([z - z_prev, z_target - z, target_vel, tau], dim=-1)
            h = self.gru(x, h)
            z_prev, z = z, z + self.out(h)
            zs.append(z)
        return torch.stack(zs, dim=1)

    def forward(self, past, target):
        """``(B, 2, D)``, ``(B, 2, D)`` model-space context -> ``(B, T, D)`` transition."""
        p, g = self.norm(past), self.norm(target)
        y = self.decoder(self.latents(p, g))
        if self.base != "none":
            context = torch.cat([p, g], dim=1)  # (B, 4, D)
            y = y * self.window[:, None] + torch.einsum("tk,bkd->btd", self.blend, context)
        return normalize_quats(self.norm.inverse(y))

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

    def forward(self, past, target):
        p, g = self.norm(past), self.norm(target)
        goal = g[:, 0]
        t_enc = self.target_enc(goal)

        def step(x, state):
            inp = torch.cat([self.frame_enc(x), self.offset_enc(goal - x), t_enc], dim=-1)
            return self.lstm(inp, state)

        state = step(p[:, 0], None)
        x = p[:, 1]
        out = []
        for _ in range(self.transition):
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
    ``offsets`` ``(J, 3)`` tensor, ``parents`` a list of ints."""
    root = pose[..., :3]
    q = pose[..., 3:].reshape(pose.shape[:-1] + (-1, 4))
    g_rot, g_pos = [q[..., 0, :]], [root]
    for j in range(1, len(parents)):
        p = parents[j]
        g_pos.append(quat_rotate(g_rot[p], offsets[j].expand_as(root)) + g_pos[p])
        g_rot.append(quat_mul(g_rot[p], q[..., j, :]))
    return torch.stack(g_pos, dim=-2)
