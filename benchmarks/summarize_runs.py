"""The issue's goals, run by run, from ``qtg bench --json`` files.

    .venv/bin/python benchmarks/summarize_runs.py RUN.json [RUN.json ...]

One row per run (time, the cost of one small NumPy call in that run, the batch-1
medians of ``model.run``, ``generate_transition`` and onnxruntime on one thread,
NumPy's time over onnxruntime's at batch 1 on one thread, and NumPy's throughput
over onnxruntime's at the largest batch with default threads), then the median of
each column over the runs and, per goal, in how many runs it was met.
"""

import argparse
import json
import sys

import numpy as np

GOALS = [  # (column, label, test)
    ("run", "`model.run` batch 1 ≤ 200 µs", lambda v: v <= 200.0),
    ("generate", "`generate_transition` batch 1 ≤ 330 µs", lambda v: v <= 330.0),
    ("run_vs_ort", "`run` / onnxruntime time, batch 1, one thread ≤ 1", lambda v: v <= 1.0),
    ("generate_vs_ort", "`generate_transition` / onnxruntime time, batch 1, one thread ≤ 1", lambda v: v <= 1.0),
    ("run_tput", "`run` throughput / onnxruntime's, largest batch, default threads ≥ 0.8", lambda v: v >= 0.8),
    ("generate_tput", "`generate_transition` throughput / onnxruntime's, largest batch, default threads ≥ 0.8",
     lambda v: v >= 0.8),
]


def row_of(doc, engine, threads, batch):
    """The row of ``engine`` at ``batch`` and the model's own transition length
    (rows without a length, from JSON version 1, are at the model's length)."""
    length = ((doc.get("model") or {}).get("config") or {}).get("transition")
    for r in doc["rows"]:
        if (r["engine"] == engine and r["threads"] == threads and r["batch"] == batch
                and r.get("length", length) == length):
            return r
    raise ValueError(f"no row {engine!r} ({threads} threads) at batch {batch}")


def summarize(doc):
    """The goal figures of one ``qtg bench`` JSON document."""
    if not doc.get("rows"):
        raise ValueError("no rows: not a qtg bench --json file?")
    big = max(r["batch"] for r in doc["rows"])
    run, gen, ort = (row_of(doc, e, "1", 1)["median_us"] for e in ("numpy run", "numpy generate", "onnxruntime"))
    ort_big = row_of(doc, "onnxruntime", "default", big)["median_us"]
    return dict(time=doc.get("time", "?"), call_us=doc.get("ufunc_call_us"), run=run, generate=gen, ort=ort,
                run_vs_ort=run / ort, generate_vs_ort=gen / ort, big=big,
                run_tput=ort_big / row_of(doc, "numpy run", "default", big)["median_us"],
                generate_tput=ort_big / row_of(doc, "numpy generate", "default", big)["median_us"])


def table(docs):
    rows = [summarize(d) for d in docs]
    big = rows[0]["big"]
    lines = ["| run | small call µs | `run` µs | `generate` µs | ORT µs | run/ORT | generate/ORT | "
             f"run ×ORT at {big} | generate ×ORT at {big} |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    cols = ["run", "generate", "ort", "run_vs_ort", "generate_vs_ort", "run_tput", "generate_tput"]
    fmt = {"run": "{:.0f}", "generate": "{:.0f}", "ort": "{:.0f}"}
    for r in rows:
        call = "-" if r["call_us"] is None else f"{r['call_us']:.2f}"
        lines.append(f"| {r['time'][11:16]} | {call} | " + " | ".join(fmt.get(c, "{:.2f}").format(r[c]) for c in cols) + " |")
    med = {c: float(np.median([r[c] for r in rows])) for c in cols}
    lines.append(f"| **median of {len(rows)}** | | " + " | ".join(("**" + fmt.get(c, "{:.2f}") + "**").format(med[c]) for c in cols) + " |")
    goals = ["", "| goal | median of the runs | runs that met it |", "|---|---:|---:|"]
    for c, label, ok in GOALS:
        n = sum(ok(r[c]) for r in rows)
        goals.append(f"| {label} | {fmt.get(c, '{:.2f}').format(med[c])} | {n} of {len(rows)} |")
    return "\n".join(lines + goals)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="qtg bench --json files")
    a = p.parse_args(argv)
    docs = []
    for path in a.runs:
        try:
            with open(path) as f:
                docs.append(json.load(f))
            summarize(docs[-1])
        except (OSError, ValueError, KeyError, TypeError) as e:
            p.error(f"{path}: {e}")
    print(table(docs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
