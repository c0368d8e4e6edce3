"""Experiment: the gate's novelty feature with a full covariance in place of a diagonal one.

    .venv/bin/python benchmarks/gate_novelty.py runs/anneal-e/best.pt --data cache/both.npz

The gate's ``novelty`` feature (:func:`qtg_runtime.form.gate_features`) is the log root mean
square of the context codes' z-scores: a diagonal Gaussian of the training codes, which sees
a code unusual in one latent direction but not an unusual *combination* (a right arm that
waves while the left stays still, where the training waves move both or the left). Here the
same feature is computed with the training codes' full covariance (whitened by the Cholesky
factor of its inverse, ridge 1e-4) and the gate is fitted both ways the way ``qtg calibrate``
fits it (the holdout and val splits at 5-60 frames, the same loss, 250 Adam steps, at most 300
windows per set; seed 0). Printed: per split and kind at 30 frames the two novelty scores and
the ungated ratio to interpolation and share of windows worse; then, for each fit, its final
loss, weights and bias, and per kind and length ``ratio/worse/g<mean gate>``. Torch, no foot
clean-up. A research script: nothing ships from it.

Run on the network shipped on 2026-12-17 (``runs/anneal-e/best.pt``, e519f4e6,
``benchmarks/results/2026-12-17-gate-novelty.txt``): the held-out wave scores higher than the
trained gestures with the full covariance (-0.24 against -0.29 to -0.55; diagonal: -0.67
against -0.54 to -0.85) but still far below locomotion (0.09 to 0.54), and the two fitted
gates are the same (loss 0.5416 against 0.5418; the held-out wave 0.84x at 30 frames against
0.83x; every kind within 0.01).
"""

import argparse
import time

import numpy as np
import torch

from qtg_export import calibration as cal, checkpoint, dataset
from qtg_runtime import form


def full_novelty_fn(model, ds, rng, per_length=2000, ridge=1e-4):
    """The full-covariance novelty of codes ``(B, 4, L)`` -> ``(B,)``, fitted on training windows."""
    codes = []
    for n in (10, 30, 60):
        index = ds.window_index("train", 1, n)
        pick = index[rng.choice(len(index), size=per_length, replace=False)]
        past, _, target = cal.split_context(torch.as_tensor(ds.windows(index=pick, length=n)))
        with torch.no_grad():
            codes.append(model.encoder(model.norm(torch.cat([past, target], 1))).reshape(-1, model.config["latent"]))
    C = torch.cat(codes).double()
    cov = torch.cov(C.T) + ridge * torch.eye(C.shape[1], dtype=torch.float64)
    whiten = torch.linalg.cholesky(torch.linalg.inv(cov)).float()
    mu = C.mean(0).float()

    def novelty(c):
        z = (c - mu) @ whiten
        return 0.5 * torch.log((z * z).mean(dim=(1, 2)) + form.GATE_EPS)
    return novelty


def setup(description):
    """The command line both gate experiments take (a checkpoint, ``--data``, ``--steps``), the
    model, the cache and the calibration windows as ``qtg calibrate`` draws them (at most 300
    per set, seed 0): ``(args, model, dataset, parents, rng, sets)``; a missing or unreadable
    file is a one-line error."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("checkpoint", help="a trained QTG checkpoint (.pt)")
    p.add_argument("--data", required=True, help="the prepared cache (.npz)")
    p.add_argument("--steps", type=int, default=250)
    a = p.parse_args()
    torch.set_num_threads(1)
    try:
        model = checkpoint.build_model(checkpoint.load(a.checkpoint, kind="qtg"), a.checkpoint)
        ds = dataset.load(a.data)
    except (OSError, ValueError) as e:
        p.error(str(e))
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    return a, model, ds, [int(x) for x in ds.parents], rng, cal.calibration_sets(model, ds, rng, max_windows=300)


def main():
    t0 = time.perf_counter()
    a, model, ds, parents, rng, sets = setup(__doc__.splitlines()[0])
    full = full_novelty_fn(model, ds, rng)
    novelty = form.GATE_FEATURES.index("novelty")
    diag_feats, full_feats = [], []
    for cases in sets:
        with torch.no_grad():
            f = cal.features_of(model, cases)
            diag_feats.append(f)
            full_feats.append(torch.cat([f[:, :novelty], full(cases.codes)[:, None], f[:, novelty + 1:]], dim=1))
    print(f"# python benchmarks/gate_novelty.py {a.checkpoint} --data {a.data} --steps {a.steps}")
    print("at 30 frames: split, kind, novelty diagonal / full, ungated ratio, share worse")
    for cases, fd, ff in zip(sets, diag_feats, full_feats):
        if cases.n != 30:
            continue
        with torch.no_grad():
            r = cal.gated_error(model, cases, parents).numpy() / cases.interp.numpy()
        for k in np.unique(cases.kinds):
            s = cases.kinds == k
            print(f"{cases.split:8s} {k:22s} diag {fd[s, novelty].mean():6.3f} full {ff[s, novelty].mean():6.3f}  "
                  f"ungated ratio {r[s].mean():.3f} worse {np.mean(r[s] > 1):.2f}")
    for name, feats in (("diagonal", diag_feats), ("full", full_feats)):
        weight, bias, history = cal.fit_gate(model, sets, feats, parents, a.steps)
        bias, loss = float(bias), history[-1][1]
        print(f"{name}: loss {loss:.5f} weight {np.round(weight.numpy(), 3).tolist()} bias {bias:.3f}")
        rows = {}
        for cases, f in zip(sets, feats):
            g = torch.sigmoid(f @ weight + bias)
            with torch.no_grad():
                e = cal.gated_error(model, cases, parents, g).numpy()
            interp = cases.interp.numpy()
            for k in np.unique(cases.kinds):
                s = cases.kinds == k
                rows.setdefault((cases.split, k), []).append(
                    f"{cases.n}:{e[s].mean() / interp[s].mean():.2f}/{np.mean(e[s] > interp[s]):.2f}/g{g[s].mean():.2f}")
        for (split, k), cells in sorted(rows.items()):
            print(f"  {split:8s} {k:22s} " + " ".join(cells))
    print(f"# {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
