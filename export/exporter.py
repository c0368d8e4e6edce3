"""``qtg export`` and ``qtg check``: a QTG checkpoint to the NumPy weight file and to ONNX,
and the three-way comparison of an exported pair.

``qtg export CHECKPOINT --onnx OUT.onnx --npz OUT.npz`` (either or both):

- the ``.npz`` is the flat weight file of :mod:`qtg_runtime.model` (every weight a
  named float32 array, plus JSON metadata with the sizes, the normalisation, the
  skeleton, fps, licence, attribution and the sha256 of the weights);
- the ``.onnx`` (opset 17) is one graph for the whole transition: the 30 decode
  steps unrolled, normalisation inside, inputs ``past`` ``(B, 2, D)`` and
  ``target`` ``(B, 2, D)``, output ``transition`` ``(B, 30, D)``, dynamic batch. It is
  traced from the torch model itself (``torch.onnx.export(dynamo=False)``) and
  checked with ``onnx.checker``.

``qtg check MODEL.npz MODEL.onnx [--checkpoint CKPT]`` runs the NumPy runtime,
onnxruntime and (when a checkpoint is given, or torch is there to rebuild the model
from the .npz) torch on the same inputs, random and real windows of the sample
clips, batch 1 and 64, then NumPy, torch and the runtime's float64 reference at 1, 10 and 60
frames on real windows, and prints the largest differences of the pose vectors and of the
global joint positions after forward kinematics.

The top level imports only numpy, the standard library and ``qtg_runtime``.
"""

import json
import os
import shutil
import sys
import tempfile

import numpy as np

from qtg_runtime import space, validate
from qtg_runtime import model as runtime_model

OPSET = 17
POSE_TOL = 1e-4  # largest absolute difference of pose vectors between engines (real windows)
# On random contexts each engine is held to the runtime's float64 reference at five times that: a
# trained recurrence amplifies float32 rounding on input far from any motion, in every engine alike
# (the model card's release notes: the network shipped after bacf5b54 had onnxruntime 3.6e-4 from
# float64 on one random window whose difference grew 1.7x a frame in all three engines, and 1e-4 on
# real windows); a wrong implementation is more than 100 times off.
RANDOM_POSE_TOL = 5 * POSE_TOL
POS_TOL_CM = 0.01  # largest difference of global joint positions (cm), real windows: POSE_TOL over ~1 m of chain
# On random contexts the same factor of five: the joints follow the pose vectors through forward
# kinematics (the model card's release notes: 35b75186, shipped after 53d88a34, had torch 0.0118 cm
# from float64 on random windows, pose 1.7e-4, and 2.5e-4 cm between every pair on real windows).
RANDOM_POS_TOL_CM = 5 * POS_TOL_CM
GATE_TOL = 1e-4  # largest difference of the safety gate's confidence
CHECK_LENGTHS = (1, 10, 60)  # lengths other than the graph's, compared between NumPy and torch
SAMPLE_DIR = os.path.join(os.path.dirname(os.path.abspath(runtime_model.__file__)), "data", "sample")


# ----------------------------------------------------------------------------- checkpoint

def load_checkpoint(path):
    """A QTG training checkpoint, loaded safely (:func:`qtg_export.checkpoint.load`)."""
    from . import checkpoint

    return checkpoint.load(path, kind="qtg")


def torch_from_checkpoint(ckpt):
    """The torch QTG of a checkpoint, eval mode (:func:`qtg_export.checkpoint.build_model`)."""
    from . import checkpoint

    return checkpoint.build_model(ckpt)


def weights_and_meta(ckpt, source=None):
    """``(weights {name: float32 array}, meta)`` of a QTG checkpoint, in the format of
    :mod:`qtg_runtime.model`."""
    model = torch_from_checkpoint(ckpt)
    weights = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.state_dict().items()}
    shapes = runtime_model.weight_shapes(model.config, runtime_model.FORMAT_VERSION)
    if set(weights) != set(shapes):
        raise ValueError(f"checkpoint weights {sorted(weights)} are not the QTG's {sorted(shapes)}")
    skel = ckpt["skeleton"]
    stats = ckpt["stats"]
    args = ckpt.get("args") or {}
    training = {k: ckpt.get(k) for k in ("epoch", "global_step", "best", "data", "init") if ckpt.get(k) is not None}
    training["best_metric"] = ckpt.get("best_metric", "mean of val and holdout MPJPE (cm)")
    if ckpt.get("calibration"):
        training["calibration"] = ckpt["calibration"]
    training["args"] = {k: v for k, v in args.items() if isinstance(v, (int, float, str, bool)) or v is None}
    if source:
        training["checkpoint"] = os.path.basename(os.fspath(source))
    meta = dict(
        kind="qtg",
        model_config=dict(model.config),
        feedback="latent",
        base_blend=model.config["base"],
        normalisation=dict(root_mean=[float(x) for x in np.float32(stats["root_mean"])],
                           root_std=[float(x) for x in np.float32(stats["root_std"])]),
        skeleton=dict(names=[str(n) for n in skel["names"]], parents=[int(p) for p in skel["parents"]],
                      offsets=[[float(x) for x in row] for row in np.asarray(skel["offsets"], np.float64)]),
        fps=float(ckpt["fps"]),
        transition_length=int(model.config["transition"]),
        context=dict(past=space.PAST, target=space.TARGET),
        inputs="model space of qtg_runtime.space: root translation (cm) + one (w, x, y, z) quaternion per joint",
        license=ckpt.get("license"),
        attribution=ckpt.get("attribution"),
        training=_jsonable(training),
    )
    return weights, meta


def _jsonable(x):
    return json.loads(json.dumps(x, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def torch_from_npz(path):
    """The torch QTG (eval mode) holding the weights of an exported ``.npz``, gate included."""
    from . import checkpoint

    return checkpoint.build_model(checkpoint.from_weight_file(path, gate=True), path)


# ----------------------------------------------------------------------------- export

def export_npz(ckpt, out, source=None):
    """Write the NumPy weight file of a checkpoint; returns its metadata."""
    weights, meta = weights_and_meta(ckpt, source)
    meta = runtime_model.save(out, weights, meta)
    runtime_model.load_model(out)  # read back: every check the runtime makes
    return meta


def length_path(onnx_path, n):
    """Where the graph of length ``n`` goes beside the default one: ``qtg.onnx`` ->
    ``qtg-60.onnx``."""
    stem, ext = os.path.splitext(os.fspath(onnx_path))
    return f"{stem}-{n}{ext}"


def export_onnx(model, out, meta=None, opset=OPSET, length=None):
    """Trace a torch QTG into one ONNX graph at ``out`` (atomically) and check it.

    An ONNX graph has one transition length (the steps are unrolled): ``length``
    (default: the model's). Outputs ``transition`` ``(B, N, D)`` and ``confidence``
    ``(B,)`` (the safety gate). ``meta`` (the weight file's metadata) is stored as JSON
    in the model's ``metadata_props`` under ``qtg_meta``, with the graph's length."""
    import warnings

    import onnx
    import torch

    from qtg_runtime import files

    D = model.config["pose_size"]
    n = int(length or model.config["transition"])
    past, target = torch.zeros(2, space.PAST, D), torch.zeros(2, space.TARGET, D)
    past[..., 3::4] = target[..., 3::4] = 1.0  # identity quaternions
    model = model.eval()
    with torch.no_grad():
        model(past, target, length=n)  # makes the length's constants outside the trace

    class Fixed(torch.nn.Module):  # the model at one length, with its confidence
        def __init__(self):
            super().__init__()
            self.model = model

        def forward(self, p, t):
            return self.model(p, t, length=n, return_confidence=True)

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "model.onnx")
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
            torch.onnx.export(Fixed(), (past, target), path, dynamo=False, opset_version=opset,
                              input_names=["past", "target"], output_names=["transition", "confidence"],
                              dynamic_axes={k: {0: "batch"} for k in ("past", "target", "transition", "confidence")},
                              do_constant_folding=True)
        graph = onnx.load(path)
    graph.doc_string = (f"QTG transition generator: past (B, {space.PAST}, {D}) and target (B, {space.TARGET}, {D}) "
                        f"model-space pose vectors -> transition (B, {n}, {D}) and confidence (B,); "
                        "metadata_props['qtg_meta'] holds the skeleton, fps, normalisation and licence.")
    # The tracer loses the static size of the output's last axis (a Concat): state it.
    out_dims = graph.graph.output[0].type.tensor_type.shape.dim
    for dim, size in zip(out_dims, ("batch", n, D)):
        if isinstance(size, str):
            dim.dim_param = size
        else:
            dim.dim_value = size
    if meta is not None:
        entry = graph.metadata_props.add()
        entry.key, entry.value = "qtg_meta", json.dumps(dict(meta, onnx_length=n), sort_keys=True)
    onnx.checker.check_model(graph, full_check=True)
    files.atomic_write_bytes(out, graph.SerializeToString())
    os.chmod(out, 0o644)
    return out


def onnx_meta(path):
    """The ``qtg_meta`` metadata of an exported ONNX graph (None when absent)."""
    import onnx

    graph = onnx.load(os.fspath(path), load_external_data=False)
    for entry in graph.metadata_props:
        if entry.key == "qtg_meta":
            return json.loads(entry.value)
    return None


def add_export_arguments(p):
    p.add_argument("checkpoint", help="a QTG checkpoint (.pt) from `qtg train`")
    p.add_argument("--npz", help="write the NumPy weight file here (e.g. qtg_runtime/models/qtg.npz)")
    p.add_argument("--onnx", help="write the ONNX graph here (e.g. qtg_runtime/models/qtg.onnx), at the model's default length")
    p.add_argument("--onnx-lengths", dest="onnx_lengths", default="",
                   help="also write graphs of these lengths beside it (e.g. 10,60 writes qtg-10.onnx, qtg-60.onnx): "
                        "an ONNX graph has one length; the NumPy runtime takes any")
    p.add_argument("--no-check", dest="check", action="store_false",
                   help="skip the comparison of the written files (done when both are written)")
    p.add_argument("--data", help="clips of the model's skeleton (a cache, or BVH files) to check on "
                                  "(default: the bundled sample, when it is of the model's skeleton)")
    p.add_argument("--license", help="the licence the model carries (default: the one its training data "
                                     "carried, from `qtg prepare --license`)")
    p.add_argument("--attribution", help="the attribution the model carries (default: its training data's)")


def _need(module, extra):
    import importlib

    try:
        importlib.import_module(module)
    except ImportError:
        raise ValueError(f"this needs {module}: pip install '.[{extra}]'") from None


def _outputs(a):
    """``[(kind, length, path)]`` of every file ``qtg export`` is asked to write, checked
    (:func:`qtg_export.paths.check_outputs`): none may be an input (the checkpoint,
    ``--data``) or another output; an existing file is replaced."""
    from . import paths

    outputs = []
    if a.npz:
        outputs.append(("npz", None, a.npz))
    if a.onnx:
        outputs.append(("onnx", None, a.onnx))
        lengths = [x.strip() for x in a.onnx_lengths.split(",") if x.strip()]
        for x in lengths:
            if not x.isdigit():
                raise ValueError(f"--onnx-lengths: {x!r} is not a whole number of frames")
            n = validate.check_length(int(x), "--onnx-lengths")
            outputs.append(("onnx", n, length_path(a.onnx, n)))
    named = [("--npz" if kind == "npz" else "--onnx" if n is None else "--onnx-lengths", path) for kind, n, path in outputs]
    paths.check_outputs(named, [("the checkpoint", a.checkpoint), ("--data", a.data)], force=True)
    return outputs


def _with_terms(meta, license=None, attribution=None):
    """``meta`` with the licence and attribution given (``qtg export --license``,
    ``--attribution``; None keeps the training data's); warns on stderr when either is
    still unknown, since every copy of a model trained on licensed data must carry them."""
    from .dataset import UNSPECIFIED

    meta = dict(meta)
    for key, value in (("license", license), ("attribution", attribution)):
        if value is not None:
            if not value.strip():
                raise ValueError(f"--{key}: empty; give the text the model must carry")
            meta[key] = value.strip()
        if not meta.get(key) or meta[key] == UNSPECIFIED:
            print(f"qtg export: warning: the model's {key} is unspecified (its training data had none): "
                  f"pass --{key} here, or to `qtg prepare`", file=sys.stderr)
    return meta


def run_export(a):
    """Write every file to a temporary folder beside its target, check them, and only
    then move them into place: a failed check leaves nothing behind."""
    if not a.npz and not a.onnx:
        raise ValueError("give --npz OUT.npz and/or --onnx OUT.onnx")
    _need("torch", "train")
    if a.onnx:
        _need("onnx", "onnx")
    outputs = _outputs(a)
    ckpt = load_checkpoint(a.checkpoint)
    weights, meta = weights_and_meta(ckpt, a.checkpoint)
    meta = _with_terms(meta, a.license, a.attribution)
    meta = dict(meta, format=runtime_model.FORMAT, format_version=runtime_model.FORMAT_VERSION,
                weights_sha256=runtime_model.weights_hash(weights))
    for _, _, path in outputs:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    staging = tempfile.mkdtemp(prefix=".qtg-export-", dir=os.path.dirname(os.path.abspath(outputs[0][2])))
    try:
        staged = [(kind, n, path, os.path.join(staging, f"{i}-{os.path.basename(path)}")) for i, (kind, n, path) in enumerate(outputs)]
        tm = torch_from_checkpoint(ckpt) if a.onnx else None
        for kind, n, path, tmp in staged:
            if kind == "npz":
                runtime_model.save(tmp, weights, meta)
                runtime_model.load_model(tmp)  # read back: every check the runtime makes
            else:
                export_onnx(tm, tmp, meta, length=n)
        if a.npz and a.onnx and a.check:
            npz_tmp = next(t for k, _, _, t in staged if k == "npz")
            onnx_tmp = next(t for k, n, _, t in staged if k == "onnx" and n is None)
            report = crosscheck(npz_tmp, onnx_tmp, checkpoint=a.checkpoint, data=a.data)
            print(format_report(report))
            if not report["ok"]:
                print("qtg export: the check failed: nothing written", file=sys.stderr)
                return 1
        for kind, n, path, tmp in staged:
            os.replace(tmp, path)
            size = os.path.getsize(path) / 1e6
            if kind == "npz":
                print(f"wrote {path} ({size:.2f} MB, sha256 {meta['weights_sha256'][:16]}...)")
            else:
                print(f"wrote {path} ({size:.2f} MB, opset {OPSET}, length {n or tm.transition})")
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return 0


# ----------------------------------------------------------------------------- cross-check

def sample_windows(n=64, seed=0, data=None, joints=None):
    """``(past (n, 2, D), target (n, 2, D))`` real context windows (random ones of the clips
    at stride 10, repeated if fewer) of ``data`` (a dataset cache, or BVH clips prepared
    into a temporary one on the model joints ``joints``; default: the bundled sample)."""
    from . import dataset

    if data is not None and str(data).endswith(".npz"):
        ds = dataset.load(data)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "sample.npz")
            dataset.prepare(data or SAMPLE_DIR, out, dataset.Config(joints=joints), progress=False,
                            joints_hint="--data must hold clips of the model's skeleton")
            ds = dataset.load(out)
    if joints is not None and list(ds.joint_names) != list(joints):
        raise ValueError(f"{data}: its joints {ds.joint_names[:3]}... are not the model's {list(joints)[:3]}...")
    w = ds.windows(None, stride=10)
    if not len(w):
        raise ValueError(f"{data or SAMPLE_DIR}: no windows of {ds.window_length} frames to check on")
    rng = np.random.default_rng(seed)
    w = w[rng.permutation(len(w))[:n]] if len(w) >= n else w[np.arange(n) % len(w)]
    return np.ascontiguousarray(w[:, :space.PAST]), np.ascontiguousarray(w[:, -space.TARGET:])


def random_windows(n, D, seed=0, root_mean=(0.0, 90.0, 0.0), root_std=(20.0, 5.0, 40.0)):
    """Random model-space context: root translations drawn around ``root_mean`` with
    ``root_std`` (default: a human-sized rig in cm; pass a model's normalisation to match
    its units), unit quaternions near the identity, so the inputs look like poses but
    are not any real one."""
    rng = np.random.default_rng(seed)
    J = (D - 3) // 4
    ctx = np.empty((n, 4, D), np.float32)
    ctx[..., :3] = rng.normal(root_mean, root_std, size=(n, 4, 3))
    q = rng.normal(size=(n, 4, J, 4)) * 0.3
    q[..., 0] += 1.0
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    ctx[..., 3:] = q.reshape(n, 4, 4 * J)
    return ctx[:, :2].copy(), ctx[:, 2:].copy()


def global_positions(pose, offsets, parents):
    """Global joint positions ``(..., J, 3)`` of model-space pose vectors ``(..., D)``."""
    root, rot = space.unpack(np.asarray(pose, np.float64))
    return space.global_positions(root, rot, offsets, parents)


def pose_difference(a, b, root_std, root_mean=0.0):
    """Largest difference of two pose-vector arrays ``(..., D)`` in the model's own units,
    relative where a value is above 1 (``np.allclose``'s reading with atol = rtol): the
    quaternion components as they are (unit quaternions: absolute), the root translation
    normalised, ``(x - root_mean) / root_std`` ``(3,)`` (the scale the network computes
    it in), and divided by ``max(1, |value|)``. Random test windows put the root far from
    the training data (a normalised height of -12: the root at 62 cm, 28 cm below the mean
    height, whose std is 2.3 cm), where float32 rounds it to about 1e-6 and the Hermite
    blend's tangents, ``n + 1`` times the context's velocities, magnify that. Returns
    ``(pose, root_cm)``: that difference, and the root's largest absolute one in cm."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.abs(a - b)
    root_cm = float(d[..., :3].max(initial=0.0))
    std, mean = np.asarray(root_std, np.float64), np.asarray(root_mean, np.float64)
    size = np.maximum(np.abs(a[..., :3] - mean), np.abs(b[..., :3] - mean)) / std
    root = d[..., :3] / std / np.maximum(size, 1.0)
    return max(float(d[..., 3:].max(initial=0.0)), float(root.max(initial=0.0))), root_cm


def compare(outputs, offsets, parents, root_std, root_mean=0.0, against=None):
    """Largest pairwise differences of ``{engine: (B, T, D)}``. Returns
    ``{"a vs b": (pose, root_cm, positions_cm)}``: see :func:`pose_difference`; the
    last is the largest distance between global joint positions after forward kinematics.
    Every pair in ``outputs``' order, or with ``against`` (one of its keys) only each
    other engine against that one."""
    names = list(outputs)
    if against is not None and against not in outputs:
        raise ValueError(f"compare against: {against!r} is not one of the engines {names}")
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:] if against in (None, a, b)]
    used = {k for pair in pairs for k in pair}
    pos = {k: global_positions(v, offsets, parents) for k, v in outputs.items() if k in used}
    res = {}
    for a, b in pairs:
        dp, dr = pose_difference(outputs[a], outputs[b], root_std, root_mean)
        dg = float(np.linalg.norm(pos[a] - pos[b], axis=-1).max())
        res[f"{a} vs {b}"] = (dp, dr, dg)
    return res


def crosscheck(npz, onnx_path, checkpoint=None, batches=(1, 64), seed=0, data=None):
    """Run every available engine on random windows and on real windows of the model's
    skeleton (``data``: a cache or BVH clips of it; by default the bundled sample when the
    model has its joints, else none); returns a report dict with ``rows`` (inputs, engine
    pair, pose diff in model units, root diff in cm, joint position diff in cm),
    ``engines``, ``skipped`` (what could not run, and why), ``ok``."""
    model = runtime_model.load_model(npz)
    D = model.pose_size
    norm = {k: model.meta["normalisation"][k] for k in ("root_mean", "root_std")}  # random roots in the model's units
    engines = {"numpy": lambda p, t: model.run(p, t, return_confidence=True)}
    skipped = {}
    try:
        sess = onnx_session(onnx_path, model, npz)
        engines["onnxruntime"] = lambda p, t: tuple(sess.run(None, {"past": p, "target": t}))
    except ImportError:
        skipped["onnxruntime"] = "onnxruntime is not installed"
    try:
        import torch

        if checkpoint:
            tm = torch_from_checkpoint(load_checkpoint(checkpoint))
        else:
            tm = torch_from_npz(npz)

        def run_torch(p, t):
            with torch.inference_mode():
                out, gate = tm(torch.from_numpy(p), torch.from_numpy(t), return_confidence=True)
                return out.numpy(), gate.numpy()

        engines["torch"] = run_torch
    except ImportError:
        skipped["torch"] = "torch is not installed"
    rows = []
    kinds = ["random"]
    if data is not None or _sample_fits(model):
        kinds.append("real")
    else:
        skipped["real windows"] = "the bundled sample is not of this model's skeleton; give --data with clips of it"
    windows = {}
    for kind in kinds:
        if kind == "real":
            past_all, target_all = sample_windows(max(batches), seed, data, model.joint_names)
        else:
            past_all, target_all = random_windows(max(batches), D, seed, **norm)
        windows[kind] = past_all, target_all
        for B in batches:
            past, target = np.ascontiguousarray(past_all[:B]), np.ascontiguousarray(target_all[:B])
            results = {k: f(past, target) for k, f in engines.items()}
            if kind == "random":  # every engine against the float64 reference (RANDOM_POSE_TOL)
                results["float64"] = model.run_reference(past, target, return_confidence=True)
            outs = {k: np.asarray(r[0]) for k, r in results.items()}
            gates = {k: np.asarray(r[1], np.float64) for k, r in results.items()}
            gate_diff = max(float(np.abs(g - gates["numpy"]).max()) for g in gates.values())
            if gate_diff > GATE_TOL:
                rows.append((f"{kind} B={B}", "confidence", gate_diff, 0.0, float("inf")))
            against = "float64" if kind == "random" else None
            for pair, diffs in compare(outs, model.offsets, model.parents, norm["root_std"], norm["root_mean"],
                                       against).items():
                rows.append((f"{kind} B={B}", pair) + diffs)
    if "torch" in engines:  # ONNX graphs have one length; the runtime and torch take any
        # Other lengths on real windows where there are any, beside the runtime's float64
        # reference: on random contexts, far from anything a trained recurrence has seen,
        # float32 rounding can grow over a long transition in either engine alike (the
        # model card's release notes), which says nothing about either implementation.
        kind = "real" if "real" in windows else "random"
        past, target = (np.ascontiguousarray(a[:4]) for a in windows[kind])
        for n in CHECK_LENGTHS:
            with torch.inference_mode():
                out_torch = tm(torch.from_numpy(past), torch.from_numpy(target), length=n).numpy()
            outs = {"numpy": model.run(past, target, length=n), "torch": out_torch,
                    "float64": model.run_reference(past, target, length=n)}
            for pair, diffs in compare(outs, model.offsets, model.parents, norm["root_std"], norm["root_mean"]).items():
                rows.append((f"{kind} B={len(past)} N={n}", pair) + diffs)
    if len(engines) < 2:
        skipped["comparison"] = "only one engine available: nothing to compare"
    ok = len(engines) >= 2 and all(dp <= pose_tolerance(case) and dg <= position_tolerance(case)
                                   for case, _, dp, _, dg in rows)
    return dict(rows=rows, engines=list(engines), skipped=skipped, ok=ok, npz=os.fspath(npz), onnx=os.fspath(onnx_path))


def pose_tolerance(case):
    """The pose-vector tolerance of a check row ``case`` ("random B=64", "real B=1 N=10", ...):
    :data:`RANDOM_POSE_TOL` on random contexts (each engine against float64), else :data:`POSE_TOL`."""
    return RANDOM_POSE_TOL if case.startswith("random") else POSE_TOL


def position_tolerance(case):
    """The joint-position tolerance (cm) of a check row ``case``, as :func:`pose_tolerance`:
    :data:`RANDOM_POS_TOL_CM` on random contexts, else :data:`POS_TOL_CM`."""
    return RANDOM_POS_TOL_CM if case.startswith("random") else POS_TOL_CM


def onnx_session(path, model, npz):
    """An onnxruntime session (one thread) of the graph ``path``, checked to be of the
    runtime ``model`` (the weight file ``npz``): its pose size and its length. A file
    that is no ONNX graph, or a graph of another size or length, is a ValueError naming
    it; ``ImportError`` without onnxruntime."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    try:
        sess = ort.InferenceSession(os.fspath(path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime's own types (InvalidProtobuf, Fail, ...), none of them exported
        reason = str(e).rpartition("failed:")[2].strip() or type(e).__name__  # ("Load model from X failed:" cut)
        raise ValueError(f"{path}: not a readable ONNX graph ({reason})") from None
    inputs, outputs = [x.name for x in sess.get_inputs()], sess.get_outputs()
    if inputs != ["past", "target"] or not outputs or outputs[0].name != "transition" or len(outputs[0].shape) != 3:
        raise ValueError(f"{path}: not a QTG graph (inputs {inputs}, outputs {[x.name for x in outputs]}; expected "
                         "inputs past, target and the output transition (B, N, D), as `qtg export` writes them)")
    _, frames, size = outputs[0].shape
    if size != model.pose_size:
        raise ValueError(f"{path}: a graph of pose size {size}, the model {npz} has {model.pose_size}: not an exported pair")
    if frames != model.transition_length:
        raise ValueError(f"{path}: a graph of {frames} frames, the model {npz} makes {model.transition_length}: "
                         f"give the graph of the model's own length (NAME.onnx, not NAME-{frames}.onnx)")
    return sess


def _sample_fits(model):
    """Whether the bundled sample clips have the model's joints and parents."""
    from qtg_runtime import bvh

    first = sorted(f for f in os.listdir(SAMPLE_DIR) if f.endswith(".bvh.gz"))[0]
    clip = bvh.load(os.path.join(SAMPLE_DIR, first))
    if not set(model.joint_names) <= set(clip.names):
        return False
    idx = [clip.index(n) for n in model.joint_names]
    return all(clip.parents[idx[j]] == idx[p] for j, p in enumerate(model.parents) if p >= 0)


def format_report(report):
    lines = [f"{'inputs':14s} {'engines':24s} {'pose (model units)':>18s} {'root (cm)':>10s} {'joints (cm)':>12s}"]
    for case, pair, dp, dr, dg in report["rows"]:
        lines.append(f"{case:14s} {pair:24s} {dp:18.2e} {dr:10.2e} {dg:12.2e}")
    for k, why in report["skipped"].items():
        lines.append(f"skipped {k}: {why}")
    verdict = "OK" if report["ok"] else "FAILED"
    lines.append(f"{verdict}: largest differences; tolerance {POSE_TOL:g} on pose vectors (quaternions, and the "
                 f"normalised root translation, relative above 1; {RANDOM_POSE_TOL:g} for random contexts, where each "
                 f"engine is held to float64), {POS_TOL_CM:g} cm on global joint positions ({RANDOM_POS_TOL_CM:g} "
                 f"for random contexts)")
    return "\n".join(lines)


def add_check_arguments(p):
    p.add_argument("npz", help="exported NumPy weight file")
    p.add_argument("onnx", help="exported ONNX graph")
    p.add_argument("--checkpoint", help="the checkpoint they came from (else torch is rebuilt from the .npz)")
    p.add_argument("--data", help="clips of the model's skeleton (a cache, or BVH files) for the real windows "
                                  "(default: the bundled sample, when it is of the model's skeleton)")


def run_check(a):
    for path in (a.npz, a.onnx):
        if not os.path.exists(path):
            raise FileNotFoundError(f"{path}: no such file")
    report = crosscheck(a.npz, a.onnx, checkpoint=a.checkpoint, data=a.data)
    print(format_report(report))
    return 0 if report["ok"] else 1
