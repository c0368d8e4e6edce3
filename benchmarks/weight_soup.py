"""Experiment: the validation score of checkpoints and of their weight averages ("soups").

    .venv/bin/python benchmarks/weight_soup.py runs/a/best.pt runs/b/best.pt runs/a/best.pt+runs/b/best.pt --data cache/both.npz

Fine-tunes of one network (warm restarts from the same weights) may lie in one basin, where
the mean of their weights can score better than any of them. Each argument is a checkpoint,
or several joined by ``+``, whose floating-point weights are averaged (the first one's
settings); printed per argument: the training's validation score
(:class:`qtg_export.train.Validation` with the default settings, ungated: the mean per-kind
ratio to interpolation over the val split and the held-out kinds at 10, 30 and 60 frames;
the runs' own logs may use other validation settings, so compare rows of one run of this
script) and its MPJPE per split and length. Torch, one thread. A research script: nothing
ships from it.

Run on the shipped network and two warm restarts of it (``benchmarks/results/2026-12-17-anneal-g-val.txt``):
no soup scores better than the best of its parts.
"""

import argparse

import torch

from qtg_export import checkpoint, dataset, train


def soup(paths):
    """The torch model whose floating-point weights are the mean of the checkpoints' ``paths``."""
    ckpts = [checkpoint.load(p, kind="qtg") for p in paths]
    first = ckpts[0]["model"]
    state = {k: (sum(c["model"][k].double() for c in ckpts) / len(ckpts)).to(v.dtype) if v.is_floating_point() else v
             for k, v in first.items()}
    return checkpoint.build_model(dict(ckpts[0], model=state), paths[0]).eval()


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+", help="checkpoints (.pt), or several joined by + (their weights averaged)")
    p.add_argument("--data", required=True, help="the prepared cache (.npz)")
    a = p.parse_args()
    torch.set_num_threads(1)
    try:
        validation = train.Validation(dataset.load(a.data), train.default_args())
        models = [soup(spec.split("+")) for spec in a.models]
    except (OSError, ValueError) as e:  # a missing or unreadable file: one line
        p.error(str(e))
    print(f"# python benchmarks/weight_soup.py {' '.join(a.models)} --data {a.data}")
    for spec, model in zip(a.models, models):
        score, record = validation(model)
        print(f"{spec}: score {score:.5f} " + " ".join(f"{k} {v}" for k, v in record.items()), flush=True)


if __name__ == "__main__":
    main()
