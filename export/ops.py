"""``qtg ops [--json]``: multiply-accumulates per transition of QTG and RTN.

The count is *measured*, not typed in: forward hooks on every ``nn.Linear``,
``nn.GRUCell`` and ``nn.LSTMCell`` of a model record each call during one real
forward pass at batch 1, so what is counted is exactly what the model's loop
calls (the QTG encoder on its 4 context frames, its GRU cell and output layer 30
times, its decoder on the 30 frames; the RTN's encoders and LSTM cell 31 times,
its decoder 30 times).

A call costs the MACs of its weight matrices per row of its input:

- ``Linear(i, o)``: ``i * o``;
- ``GRUCell(i, h)``: ``3 h (i + h)`` (input and hidden matrices, 3 gates);
- ``LSTMCell(i, h)``: ``4 h (i + h)`` (4 gates).

Biases, activations, gate nonlinearities, quaternion normalisation and the QTG's
fixed ``(T, 4)`` blend of the context are element-wise or tiny and are not
counted; ``qtg ops`` (without ``--json``) also prints PyTorch's own count of every
matrix product (``torch.utils.flop_counter``), which does include the blend, as a
cross-check.

Default sizes are the shipped model's (``qtg_runtime.load_model().config``), or
another weight file's (``--model``); without a file (``path=None``) the defaults
of :class:`qtg_export.model.QTG`; the RTN is the Harvey & Pal configuration of
:class:`qtg_export.model.RTN` at the same pose size.
"""

import inspect
import json
import os

import qtg_runtime
from qtg_runtime import model as runtime_model
from qtg_runtime.space import PAST, TARGET

DEFAULT_POSE_SIZE = 3 + 4 * 21  # 21 model joints
# Largest sizes counted: the count builds the model, whose GRU alone holds 3 G (3 L + 1 + G)
# weights (50 MB at these bounds); the shipped model is 48 / 192 / 48 wide, 21 joints.
MAX_WIDTH = 1024  # --latent, --hidden, --gru
MAX_JOINTS = 256  # --pose-size up to 3 + 4 x 256


def module_macs(module, inp):
    """MACs of one call of ``module`` on input tensor ``inp`` (``(..., in)``), or None
    for a module that is not counted."""
    from torch import nn

    if isinstance(module, nn.Linear):
        per_row = module.in_features * module.out_features
        rows = inp.numel() // module.in_features
    elif isinstance(module, (nn.GRUCell, nn.LSTMCell)):
        gates = 3 if isinstance(module, nn.GRUCell) else 4
        per_row = gates * module.hidden_size * (module.input_size + module.hidden_size)
        rows = inp.numel() // module.input_size
    else:
        return None
    return per_row * rows


def count_macs(model, past, target):
    """Measured MACs of one forward ``model(past, target)``.

    Returns ``(total, per_module)``: the total over the batch, and a dict from the
    module's name to ``[calls, macs]``. Divide by the batch size for MACs per
    transition (:func:`macs_per_transition` does)."""
    import torch
    from torch import nn

    per_module = {}
    handles = []

    def hook(name):
        def fn(module, args, output):
            macs = module_macs(module, args[0])
            entry = per_module.setdefault(name, [0, 0])
            entry[0] += 1
            entry[1] += macs
        return fn

    for name, m in model.named_modules():
        if isinstance(m, (nn.Linear, nn.GRUCell, nn.LSTMCell)):
            handles.append(m.register_forward_hook(hook(name)))
    try:
        with torch.no_grad():
            model(past, target)
    finally:
        for h in handles:
            h.remove()
    return sum(v[1] for v in per_module.values()), per_module


def context(pose_size, batch=1):
    """Plausible model-space context ``past (B, 2, D)``, ``target (B, 2, D)``:
    root at the origin and identity quaternions (the count does not depend on values)."""
    import torch

    pose = torch.zeros(batch, 1, pose_size)
    pose[..., 3::4] = 1.0
    return pose.expand(batch, PAST, pose_size).clone(), pose.expand(batch, TARGET, pose_size).clone()


def macs_per_transition(model):
    """``(macs, per_module)`` per 30-frame transition (one forward at batch 1)."""
    pose_size = model.config["pose_size"]
    past, target = context(pose_size)
    return count_macs(model, past, target)


def torch_matmul_macs(model):
    """PyTorch's own count of every matrix product of one forward at batch 1
    (``torch.utils.flop_counter``: FLOPs / 2), a cross-check that also sees the
    products no module makes (the QTG's blend)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    past, target = context(model.config["pose_size"])
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model(past, target)
    return counter.get_total_flops() // 2


def shipped_config(path):
    """The QTG configuration of a NumPy weight file: its ``model_config``
    (``pose_size``, ``latent``, ``hidden``, ``gru``, ``base``, ``transition``, ...), as
    the runtime reads it; a ValueError or FileNotFoundError naming the file when it
    is not a valid weight file."""
    return dict(qtg_runtime.load_model(path).config)


def default_config():
    """The sizes of :class:`qtg_export.model.QTG`'s defaults, at pose size 87 (21 joints)."""
    from .model import QTG

    params = inspect.signature(QTG).parameters
    cfg = {k: p.default for k, p in params.items()
           if p.default is not inspect.Parameter.empty and k not in ("root_mean", "root_std")}
    return dict(cfg, pose_size=DEFAULT_POSE_SIZE)


def qtg_config(pose_size=None, latent=None, hidden=None, gru=None, path=runtime_model.default_path()):
    """``(config, source)``: the QTG sizes to count: the configuration of the weight
    file ``path`` (None: the model defaults), then the given overrides."""
    if path is None:
        cfg, source = default_config(), "export.model defaults"
    else:
        cfg, source = shipped_config(path), os.path.relpath(path)
    for k, v in dict(pose_size=pose_size, latent=latent, hidden=hidden, gru=gru).items():
        if v is not None:
            cfg[k] = check_size(k, v)
            source = "command line"
    return cfg, source


def check_size(name, value):
    """``value`` as an int, or a ValueError naming the option ``--name``: a width from 1 to
    :data:`MAX_WIDTH`, a pose size ``3 + 4 J`` (J from 1 to :data:`MAX_JOINTS`)."""
    option = f"--{name.replace('_', '-')}"
    value = int(value)
    if name != "pose_size":
        if not 1 <= value <= MAX_WIDTH:
            raise ValueError(f"{option} must be a whole number from 1 to {MAX_WIDTH}, got {value}")
    elif not (7 <= value <= 3 + 4 * MAX_JOINTS and (value - 3) % 4 == 0):
        raise ValueError(f"{option} must be 3 + 4 x joints (the root position and one quaternion per joint: 7, 11, "
                         f"..., up to {3 + 4 * MAX_JOINTS} for {MAX_JOINTS} joints), got {value}")
    return value


def count(pose_size=None, latent=None, hidden=None, gru=None, path=runtime_model.default_path()):
    """Count both models. Returns a dict with ``qtg``, ``rtn``, ``pose_size``, the
    QTG configuration, per-module breakdowns and torch's cross-check counts."""
    import torch

    from .model import QTG, RTN

    cfg, source = qtg_config(pose_size, latent, hidden, gru, path)
    torch.manual_seed(0)
    qtg = QTG(**cfg).eval()
    rtn = RTN(cfg["pose_size"], transition=cfg["transition"]).eval()
    q, q_parts = macs_per_transition(qtg)
    r, r_parts = macs_per_transition(rtn)
    return dict(qtg=int(q), rtn=int(r), pose_size=int(cfg["pose_size"]), config=cfg, config_source=source,
                rtn_config=rtn.config, qtg_modules=q_parts, rtn_modules=r_parts,
                qtg_torch=int(torch_matmul_macs(qtg)), rtn_torch=int(torch_matmul_macs(rtn)))


def add_ops_arguments(p):
    p.add_argument("--json", action="store_true", help='print {"qtg": N, "rtn": N, "pose_size": D} only')
    p.add_argument("--model", default=runtime_model.default_path(), help="exported .npz whose configuration to count (default: the shipped model)")
    p.add_argument("--latent", type=int, help="QTG latent size (default: the shipped model's)")
    p.add_argument("--hidden", type=int, help="QTG auto-encoder hidden width")
    p.add_argument("--gru", type=int, help="QTG GRU state size")
    p.add_argument("--pose-size", dest="pose_size", type=int, help="pose vector size D (default 87: 21 joints)")


def run_ops(a):
    res = count(a.pose_size, a.latent, a.hidden, a.gru, path=a.model)
    if a.json:
        print(json.dumps({"qtg": res["qtg"], "rtn": res["rtn"], "pose_size": res["pose_size"]}))
        return 0
    cfg = res["config"]
    print(f"multiply-accumulates per {cfg['transition']}-frame transition (batch 1, measured with forward hooks)")
    print(f"QTG sizes from {res['config_source']}: pose {cfg['pose_size']}, latent {cfg['latent']}, "
          f"hidden {cfg['hidden']}, gru {cfg['gru']}, base {cfg['base']}")
    for kind in ("qtg", "rtn"):
        print(f"\n{kind.upper():4s} {'module':14s} {'calls':>6s} {'MACs':>12s}")
        for name, (calls, macs) in res[f"{kind}_modules"].items():
            print(f"     {name:14s} {calls:6d} {macs:12,d}")
        print(f"     {'total':14s} {'':6s} {res[kind]:12,d}   (torch flop counter, all matmuls: {res[kind + '_torch']:,d})")
    print(f"\nQTG / RTN = {res['qtg'] / res['rtn']:.2%} (goal: at most 20%)")
    return 0
