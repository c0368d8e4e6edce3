"""The report of ``qtg evaluate``: results.json, results.csv, results.md, error_per_frame.png.

Everything here reads the results dict built by :mod:`qtg_export.evaluate` (its layout:
:data:`qtg_export.evaluate.RESULTS_SCHEMA`) and writes files atomically; nothing here
measures. matplotlib is imported inside :func:`plot_error_per_frame`.
"""

import csv
import io
import json
import os

import numpy as np

from qtg_runtime.files import atomic_write_bytes

from .evaluate import ERROR_KEYS, FOOT_KEYS, SEAM_KEYS, method_names

LABELS = {"qtg": "QTG", "qtg_no_feet": "QTG without the foot clean-up", "interpolation": "Interpolation", "inertialization": "Inertialization (quintic)",
          "inertialization_spring": "Inertialization (spring)", "zero_velocity": "Zero velocity",
          "ground_truth": "Ground truth"}
# The CSV's columns from a method's comparison with interpolation (evaluate.compare).
VS_COLUMNS = ("interpolation_mpjpe_cm", "ratio", "windows_worse", "windows_worse_10pct", "interpolation_first3_cm",
              "first3_ratio")
CSV_COLUMNS = (("length", "method", "group", "name", "windows") + ERROR_KEYS + FOOT_KEYS + SEAM_KEYS + VS_COLUMNS
               + ("confidence_mean", "confidence_median"))


def label(name):
    return LABELS.get(name, name)


def _fmt(x, digits=2):
    return "–" if x is None else f"{x:.{digits}f}"


def _pct(x):
    return "–" if x is None else f"{100 * x:.0f}%"


def _row(cells):
    return "| " + " | ".join(cells) + " |"


def _header(cells, numeric_from=1):
    return [_row(cells), "| " + " | ".join("---" if i < numeric_from else "---:" for i in range(len(cells))) + " |"]


def _compared(r):
    """The methods compared with interpolation at one length, in table order."""
    return [n for n in method_names(r["methods"]) if n in r["vs_interpolation"]]


# ----------------------------------------------------------------------------- Markdown

def sources(results):
    """Every source that has windows at some length, sorted."""
    return sorted({s for r in results["by_length"].values() for s in r["by_source"]})


def intro(results, command):
    lengths = ", ".join(map(str, results["lengths"]))
    return [
        "# Transition quality: `qtg evaluate`",
        "",
        f"Each method generated the in-between frames of held-out windows cut from {results['clips']} clips "
        f"(split `{results['split']}` of {', '.join(f'`{d}`' for d in results['data'])}, {results['fps']:g} fps), "
        f"and its frames were compared with the captured motion. A window is 2 past frames, the N generated frames "
        f"and 2 target frames, one window every {results['stride']} frames; transition lengths N: {lengths}. "
        f"Sources: {', '.join(f'`{s}`' for s in sources(results))}.",
        "",
        f"Command: `{command}`",
        "",
        "How to read it: the error is the MPJPE, the mean distance in cm of every joint from where it really was, "
        "over the generated frames. Motion kinds differ hugely in scale (a gesture moves a few cm, a run a metre), "
        "so one mean over all windows would let the large kinds hide the small ones. Every method is therefore "
        "compared with interpolation (the simplest classical blend) on the same windows, kind by kind: "
        "**×** is the ratio of the two errors (below 1: better than interpolation) and **worse** the share of "
        "windows where the method's error is higher than interpolation's. The *mean of per-kind ratios* counts "
        "every kind once, whatever its scale and size.",
    ]


def across_lengths(results):
    """Mean of per-kind ratios and share of worse windows, per method and length."""
    rows = {}
    for n in results["lengths"]:
        r = results["by_length"][str(n)]
        for m in _compared(r):
            v = r["vs_interpolation"][m]
            rows.setdefault(m, {})[n] = (f"{_fmt(v['mean_kind_ratio'])}× · {_pct(v['windows_worse'])} worse "
                                         f"({_pct(v['windows_worse_10pct'])} by over 10%)")
    if not rows:
        return []
    out = ["", "## Every length at a glance", "",
           "Mean of the per-kind ratios to interpolation, and the share of all windows where the method is worse "
           "(in brackets: more than 10% worse, the worse windows that are not a near tie):", ""]
    out += _header(["Method"] + [f"{n} frames" for n in results["lengths"]])
    for m, cells in rows.items():
        out.append(_row([label(m)] + [cells.get(n, "not evaluated") for n in results["lengths"]]))
    return out


def per_group_table(r, group):
    """Error per kind (``group`` ``kind``) or per source: interpolation's cm, and for every
    other method its cm, ratio and share of worse windows; then all windows and the mean
    of the per-kind ratios."""
    counts = r[f"by_{group}"]
    methods = _compared(r)
    if not counts or not methods:
        return []
    interp = r["methods"]["interpolation"][f"per_{group}"]
    out = _header([group.capitalize(), "Windows", "Interpolation"] + [label(m) for m in methods])

    def cell(c):
        return f"{_fmt(c['mpjpe_cm'])} cm · {_fmt(c['ratio'])}× · {_pct(c['windows_worse'])} worse"

    for k, count in counts.items():
        cells = [cell(r["vs_interpolation"][m][f"per_{group}"][k]) for m in methods]
        out.append(_row([k, str(count["windows"]), f"{_fmt(interp[k]['mpjpe_cm'])} cm"] + cells))
    out.append(_row(["**all windows**", str(r["windows"]), f"{_fmt(r['methods']['interpolation']['mpjpe_cm'])} cm"]
                    + [cell(r["vs_interpolation"][m]) for m in methods]))
    if group == "kind":
        out.append(_row(["**mean of per-kind ratios**", "", ""]
                        + [f"{_fmt(r['vs_interpolation'][m]['mean_kind_ratio'])}×" for m in methods]))
    return out


def first_frames_table(r):
    """The error over the first three generated frames per kind, against interpolation's."""
    methods = _compared(r)
    if not r["by_kind"] or not methods:
        return []
    out = _header(["Kind", "Interpolation"] + [label(m) for m in methods])
    for k in r["by_kind"]:
        c = {m: r["vs_interpolation"][m]["per_kind"][k] for m in methods}
        first = next(iter(c.values()))["interpolation_first3_cm"]
        out.append(_row([k, f"{_fmt(first)} cm"] + [f"{_fmt(v['first3_cm'])} cm · {_fmt(v['first3_ratio'])}×"
                                                     for v in c.values()]))
    return out


def metrics_table(r):
    """Every metric over all windows, the ground truth's foot and seam figures beside them."""
    out = _header(["Method", "MPJPE (cm)", "first 3 frames (cm)", "MAE", "L2P", "L2Q", "NPSS", "Foot skate (cm/frame)",
                   "Foot contact share", "Foot contact accuracy", "Seam velocity jump, start / end (cm/frame)",
                   "Seam acceleration jump, start / end (cm/frame²)"])
    for n in method_names(r["methods"]) + ["ground_truth"]:
        m = r["methods"][n]
        if n == "ground_truth":
            err = ["–"] * 6
        else:
            err = [_fmt(m["mpjpe_cm"]), _fmt(m["mpjpe_cm_first3"]), _fmt(m["mae"], 4), _fmt(m["l2p"], 3),
                   _fmt(m["l2q"], 3), _fmt(m["npss"], 4)]
        feet = [_fmt(m["foot_skate_cm"]), _pct(m["foot_contact_share"]),
                "–" if n == "ground_truth" else _pct(m["foot_contact_accuracy"])]
        seam = [f"{_fmt(m['seam_velocity_jump_start_cm'])} / {_fmt(m['seam_velocity_jump_end_cm'])}",
                f"{_fmt(m['seam_acceleration_jump_start_cm'])} / {_fmt(m['seam_acceleration_jump_end_cm'])}"]
        out.append(_row([label(n)] + err + feet + seam))
    return out


def confidence_table(r, name):
    """A method's confidence per kind: mean and quartiles."""
    c = r["confidence"][name]
    out = _header(["Kind", "Windows", "Mean", "25% / median / 75%", "min / max"])
    for k, v in list(c["per_kind"].items()) + [("**all windows**", c)]:
        out.append(_row([k, str(v["windows"]), _fmt(v["mean"], 3),
                         f"{_fmt(v['q25'], 3)} / {_fmt(v['median'], 3)} / {_fmt(v['q75'], 3)}",
                         f"{_fmt(v['min'], 3)} / {_fmt(v['max'], 3)}"]))
    return out


def length_section(r):
    n = r["length"]
    out = ["", f"## {n}-frame transitions ({r['windows']} windows)"]
    parts = [("Error per motion kind", per_group_table(r, "kind")),
             ("Error per source (capture archive)", per_group_table(r, "source") if len(r["by_source"]) > 1 else []),
             ("The first three generated frames per kind (where a wrong correction shows first)", first_frames_table(r)),
             ("Every metric over all windows", metrics_table(r))]
    parts += [(f"Confidence of {label(m)} (its safety gate's weight on the learned correction: 1 = full correction, "
               "0 = the classical blend)", confidence_table(r, m)) for m in r["confidence"]]
    for title, table in parts:
        if table:
            out += ["", f"### {title}", ""] + table
    out += [""] + [f"Not evaluated at {n} frames: {label(m)}: {why}." for m, why in r["unavailable"].items()]
    return out


def glossary(results):
    s = results["settings"]
    feet = ", ".join(s["foot_joints"]) or "no foot joints"
    return ["", "## Definitions", "",
            "- **MPJPE**: mean per-joint global position error over the model joints, in cm.",
            "- **MAE**: mean absolute error of the model-space pose vector (root z-normalised): the QTG paper's loss.",
            f"- **L2P, L2Q, NPSS**: the LaFAN1 benchmark's metrics (L2P statistics: {s['stats']}).",
            f"- **Foot skate**: mean horizontal speed of {feet} over the steps they are in contact (within "
            f"{s['contact_height_cm']:g} cm of their floor height); **contact share**: the share of foot steps planted "
            f"(that low and slower than {s['planted_speed_cm']:g} cm/frame); **contact accuracy**: the share of foot "
            "steps whose planted label agrees with the captured motion's.",
            "- **Seam jumps**: the change of joint velocity (acceleration) across the last-past/first-generated "
            "and last-generated/first-target frames.",
            "- **Inertialization**: Bollo's quintic offset decay (GDC 2018); **zero velocity**: the last past "
            "frame held."]


def markdown(results, command):
    """results.md: the introduction, a table across lengths, each length's tables, the definitions."""
    lines = intro(results, command) + across_lengths(results)
    for n in results["lengths"]:
        lines += length_section(results["by_length"][str(n)])
    lines += [f"Not evaluated: {label(m)}: {why}." for m, why in results["unavailable"].items()]
    if results["settings"].get("foot_metrics_unavailable"):
        lines += [f"Not evaluated: foot metrics (skate, contact share and accuracy): {results['settings']['foot_metrics_unavailable']}."]
    lines += glossary(results)
    text = "\n".join(lines)
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text.strip() + "\n"


# ----------------------------------------------------------------------------- CSV

def csv_rows(results):
    """One dict per (length, method, group, name): ``group`` is ``all``, ``kind`` or ``source``."""
    for n in results["lengths"]:
        r = results["by_length"][str(n)]
        for m in method_names(r["methods"]) + ["ground_truth"]:
            summary, vs, conf = r["methods"][m], r["vs_interpolation"].get(m), r["confidence"].get(m)
            groups = [("all", "all", summary, vs, conf)]
            for g in ("kind", "source"):
                groups += [(g, k, s, vs and vs[f"per_{g}"].get(k), conf and conf[f"per_{g}"].get(k))
                           for k, s in summary[f"per_{g}"].items()]
            for group, name, s, v, c in groups:
                row = dict(s, length=n, method=m, group=group, name=name)
                if v:
                    row.update({k: v[k] for k in VS_COLUMNS})
                if c:
                    row.update(confidence_mean=c["mean"], confidence_median=c["median"])
                yield row


def csv_text(results):
    """results.csv: :func:`csv_rows` in :data:`CSV_COLUMNS`, empty cells where a figure does not apply."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for row in csv_rows(results):
        w.writerow(["" if row.get(c) is None else row.get(c) for c in CSV_COLUMNS])
    return buf.getvalue()


# ----------------------------------------------------------------------------- PNG

def plot_error_per_frame(results, path):
    """error_per_frame.png: MPJPE against the transition frame for every method, one panel
    per length (like Fig. 3 of the QTG paper)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    lengths = results["lengths"]
    fig, axes = plt.subplots(1, len(lengths), figsize=(6.4 * len(lengths), 4.0), dpi=120, squeeze=False)
    for ax, n in zip(axes[0], lengths):
        r = results["by_length"][str(n)]
        m = r["methods"]
        names = method_names(m)
        # Zero velocity grows far beyond the others: keep the scale of the rest (as Fig. 3 does).
        others = [max(m[k]["mpjpe_cm_per_frame"]) for k in names if k != "zero_velocity"]
        top = 1.4 * max(others) if others and max(others) > 0 else None
        for k in names:
            f = m[k]["mpjpe_cm_per_frame"]
            off = ", off scale" if top is not None and max(f) > top else ""
            ax.plot(np.arange(1, len(f) + 1), f, marker="o", markersize=2.5,
                    label=f"{label(k)} ({m[k]['mpjpe_cm']:.2f} cm mean{off})")
        ax.set_xlabel(f"transition frame ({results['fps']:g} fps)")
        ax.set_ylabel("mean per-joint position error (cm)")
        ax.set_title(f"{n} frames, {r['windows']} windows ({results['split']})")
        ax.set_xlim(1, max(n, 2))
        ax.set_ylim(0, top)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def write_outputs(results, out, command, plot=True):
    """Write results.json, results.csv, results.md (and error_per_frame.png) to ``out``."""
    os.makedirs(out, exist_ok=True)
    atomic_write_bytes(os.path.join(out, "results.json"), (json.dumps(results, indent=2) + "\n").encode())
    atomic_write_bytes(os.path.join(out, "results.csv"), csv_text(results).encode())
    atomic_write_bytes(os.path.join(out, "results.md"), markdown(results, command).encode())
    if plot:
        plot_error_per_frame(results, os.path.join(out, "error_per_frame.png"))
