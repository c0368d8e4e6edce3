"""Pictures of transitions: a strip of stills (like Fig. 1 of the QTG paper) and an animation.

Both take ``rows``: a list of ``(label, positions (F, J, 3))`` in world space (Y up,
cm), the first row the generated transition and the others (the ground truth)
drawn beside it in the same layout and scale; ``parents`` ``(J,)`` of those joints;
and ``phases``: ``F`` labels 'past', 'generated' or 'target'.

The views: the *side view* looks at the character from its right, with the
horizontal axis along the path (from the first frame's root to the last's); the
*top view* looks down, the same horizontal axis, the character's left up the page.
matplotlib is imported inside the functions, with the Agg backend.
"""

import io
import textwrap

import numpy as np

from qtg_runtime.files import atomic_write_bytes

COLOURS = {"past": "#2b8a3e", "generated": "#d6336c", "target": "#1c5fbf", "truth": "#868e96"}
LABELS = {"past": "past context (A)", "generated": "generated", "target": "target context (B)", "truth": "ground truth transition"}
UP = np.array([0.0, 1.0, 0.0])


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend; a ValueError saying what to install when
    matplotlib or pillow is missing (call it first to know before any work)."""
    try:
        import matplotlib
        import PIL  # noqa: F401  (the GIF writer, and matplotlib's PNG support)
    except ImportError as e:
        raise ValueError(f"pictures need matplotlib and pillow ({e}); install them with pip install 'qtg[plot]'") from None

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def path_axes(positions):
    """Unit ground vectors ``(along (3,), left (3,))``: ``along`` from the root's first
    position to its last (world +Z if they are closer than 10 cm), ``left = up x along``."""
    d = positions[-1, 0] - positions[0, 0]
    d[1] = 0.0
    n = np.linalg.norm(d)
    along = d / n if n > 10.0 else np.array([0.0, 0.0, 1.0])
    return along, np.cross(UP, along)


def project(positions, along, left, origin):
    """Side-view ``(..., 2)`` (along, height) and top-view ``(..., 2)`` (along, left) coordinates."""
    p = positions - origin
    x = p @ along
    return np.stack([x, p[..., 1]], -1), np.stack([x, p @ left], -1)


def still_frames(phases, every):
    """Frames drawn as stills: the last past frame, a generated frame every ``every``
    frames (centred in the transition) and the first target frame."""
    ph = list(phases)
    gen = [i for i, p in enumerate(ph) if p == "generated"]
    last_past = max(i for i, p in enumerate(ph) if p == "past")
    first_target = min(i for i, p in enumerate(ph) if p == "target")
    start = (len(gen) - 1 - every * ((len(gen) - 1) // every)) // 2
    return [last_past] + gen[start::every] + [first_target]


def _segments(points, parents):
    """``(J - 1, 2, 2)`` bone segments of one pose's 2-D points ``(J, 2)``."""
    j = np.arange(1, len(parents))
    return np.stack([points[parents[j]], points[j]], axis=1)


def _layout(rows):
    """The shared projection and the axis limits of every panel."""
    first = rows[0][1]
    along, left = path_axes(first)
    origin = first[0, 0] * np.array([1.0, 0.0, 1.0])
    side, top = zip(*(project(p, along, left, origin) for _, p in rows))
    side, top = np.concatenate([s.reshape(-1, 2) for s in side]), np.concatenate([t.reshape(-1, 2) for t in top])
    pad = 15.0
    x = (side[:, 0].min() - pad, side[:, 0].max() + pad)
    y_side = (min(0.0, side[:, 1].min()) - 5.0, side[:, 1].max() + pad)
    half = max(np.abs(top[:, 1]).max() + pad, 40.0)
    return dict(along=along, left=left, origin=origin, x=x, side=y_side, top=(-half, half))


def _colour(phase, truth_row):
    return COLOURS["truth"] if (truth_row and phase == "generated") else COLOURS[phase]


def _style(ax, lim_x, lim_y, ylabel, xlabel=None):
    ax.set_xlim(*lim_x)
    ax.set_ylim(*lim_y)
    ax.set_aspect("equal", adjustable="box")
    ax.set_ylabel(ylabel, fontsize=8)
    if xlabel:
        ax.set_xlabel(xlabel, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, color="#e9ecef", linewidth=0.6)
    ax.set_axisbelow(True)


def _legend(fig, with_truth, y=0.955):
    from matplotlib.lines import Line2D

    keys = ["past", "generated", "target"] + (["truth"] if with_truth else [])
    handles = [Line2D([], [], color=COLOURS[k], linewidth=2.5, label=LABELS[k]) for k in keys]
    fig.legend(handles=handles, loc="upper center", ncol=len(keys), frameon=False, fontsize=9, bbox_to_anchor=(0.5, y))


def _panels(n_rows, L, max_w=14.0, max_h=11.0, title_lines=1, min_w=9.0):
    """Figure size (inches) and each panel's rectangle (figure fractions), keyed by
    ``(row, view)`` with view 0 the side view and 1 the top view, and whether the
    views are stacked. Each row's side view goes above its top view (stacked) or
    beside it, whichever draws larger within ``max_w`` x ``max_h`` inches. Every
    panel has the same scale (inches per cm), so equal aspect holds."""
    span = L["x"][1] - L["x"][0]
    hs, ht = L["side"][1] - L["side"][0], L["top"][1] - L["top"][0]
    left, right, top, bottom, gap_x, gap_y = 0.8, 0.25, 0.95 + 0.22 * (title_lines - 1), 0.6, 0.9, 0.8

    def fit(stacked):
        cols = 1 if stacked else 2
        bands = [hs, ht] * n_rows if stacked else [max(hs, ht)] * n_rows
        scale = min((max_w - left - right - (cols - 1) * gap_x) / (cols * span),
                    (max_h - top - bottom - (len(bands) - 1) * gap_y) / sum(bands))
        return scale, cols, bands

    stacked = fit(True)[0] >= fit(False)[0]
    scale, cols, bands = fit(stacked)
    width = (cols - 1) * gap_x + cols * span * scale
    pad = max(0.0, (min_w - left - right - width) / 2)
    W = left + right + width + 2 * pad
    H = top + bottom + (len(bands) - 1) * gap_y + sum(bands) * scale
    rects = {}
    y = H - top
    for b, band in enumerate(bands):
        for k in range(2) if not stacked else [b % 2]:
            r = b // 2 if stacked else b
            h = (hs if k == 0 else ht) * scale
            x = pad + left + (0 if stacked else k * (span * scale + gap_x))
            rects[(r, k)] = (x / W, (y - h) / H, span * scale / W, h / H)
        y -= band * scale + gap_y
    return (W, H), rects, stacked


def labelled(frames, xs, gap):
    """The frames whose number is written over their still: in order, each one whose
    position ``xs`` is more than ``gap`` from every one already written (a character
    standing still would stack every number on one spot)."""
    kept = []
    for f, x in zip(frames, xs):
        if all(abs(x - y) > gap for y in kept):
            kept.append(x)
            yield f


def strip(path, rows, parents, phases, every=5, title=None, dpi=110):
    """Write a PNG strip: for each row a side view and a top view, stills every
    ``every`` generated frames (see :func:`still_frames`) and the root's path over
    all frames, coloured by phase. Written atomically. Returns ``path``."""
    plt = pyplot()
    from matplotlib.collections import LineCollection

    parents = np.asarray(parents)
    L = _layout(rows)
    frames = still_frames(phases, every)
    size, rects, stacked = _panels(len(rows), L)
    if title:
        title = textwrap.fill(title, width=max(40, int(size[0] * 8.5)), break_on_hyphens=False)
        size, rects, stacked = _panels(len(rows), L, title_lines=title.count("\n") + 1)
    fig = plt.figure(figsize=size)
    for r, (label, pos) in enumerate(rows):
        truth_row = r > 0
        side, top = project(pos, L["along"], L["left"], L["origin"])
        for k, (pts, lim, name) in enumerate(((side, L["side"], "height (cm)"), (top, L["top"], "left (cm)"))):
            ax = fig.add_axes(rects[(r, k)])
            view = "side view" if k == 0 else "top view (from above)"
            _style(ax, L["x"], lim, name, None if (stacked and k == 0) else "along the path (cm)")
            ax.set_title(f"{label}: {view}", fontsize=9, loc="left")
            if k == 0:
                ax.axhline(0.0, color="#adb5bd", linewidth=0.8)
            # Root path, every frame, coloured by phase.
            root = pts[:, 0]
            segs = np.stack([root[:-1], root[1:]], axis=1)
            ax.add_collection(LineCollection(segs, colors=[_colour(p, truth_row) for p in phases[1:]],
                                             linewidths=1.0, alpha=0.8, linestyles="dotted"))
            for f in frames:
                c = _colour(phases[f], truth_row)
                ax.add_collection(LineCollection(_segments(pts[f], parents), colors=c, linewidths=1.6,
                                                 alpha=0.95, capstyle="round"))
                ax.plot(*pts[f, 0], "o", color=c, markersize=2.5)
            if k == 0:
                x0, x1 = ax.get_xlim()
                for f in labelled(frames, pts[frames, 0, 0], 0.04 * (x1 - x0)):
                    ax.text(pts[f, 0, 0], lim[1] - 3.0, str(f), fontsize=6, ha="center", va="top", color="#495057")
    W, H = size
    if title:
        fig.text(0.5, 1.0 - 0.12 / H, title, fontsize=11, ha="center", va="top")
    _legend(fig, len(rows) > 1, 1.0 - (0.42 + 0.22 * (title.count("\n") if title else 0)) / H)
    fig.text(1.0 - 0.1 / W, 0.06 / H, f"stills: frames {', '.join(map(str, frames))} of 0-{len(phases) - 1}; "
             "dotted: the root's path", ha="right", va="bottom", fontsize=7, color="#495057")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def animate(path, rows, parents, phases, fps=30.0, title=None, hold=0.4, dpi=72):
    """Write the transition played back as a looping GIF (pillow): the first row's
    skeleton coloured by phase, the other rows (the ground truth) as grey ghosts,
    side view above top view; the first and last frames are held ``hold`` seconds
    longer. The axes are drawn once and the skeletons blitted over them, so it is
    quick. Written atomically. Returns ``path``."""
    plt = pyplot()
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from PIL import Image

    parents = np.asarray(parents)
    L = _layout(rows)
    proj = [project(p, L["along"], L["left"], L["origin"]) for _, p in rows]
    span = L["x"][1] - L["x"][0]
    hs = [L["side"][1] - L["side"][0], L["top"][1] - L["top"][0]]
    width = 7.0
    fig, axes = plt.subplots(2, 1, figsize=(width, (width - 0.8) * sum(hs) / span + 1.9),
                             gridspec_kw=dict(height_ratios=hs))
    for ax, lim, name, view in ((axes[0], L["side"], "height (cm)", "side view"),
                                (axes[1], L["top"], "left (cm)", "top view (from above)")):
        _style(ax, L["x"], lim, name, "along the path (cm)" if ax is axes[1] else None)
        ax.set_title(view, fontsize=8, loc="left")
    axes[0].axhline(0.0, color="#adb5bd", linewidth=0.8)
    for r, (side, top) in enumerate(proj):
        for ax, pts in ((axes[0], side), (axes[1], top)):
            ax.plot(pts[:, 0, 0], pts[:, 0, 1], ":", color=COLOURS["truth"] if r else COLOURS["generated"], linewidth=0.8)
    ghosts = [[ax.add_collection(LineCollection([], colors=COLOURS["truth"], linewidths=1.4, alpha=0.7, animated=True))
               for ax in axes] for _ in proj[1:]]
    bones = [ax.add_collection(LineCollection([], linewidths=2.0, animated=True)) for ax in axes]
    text = axes[0].text(0.01, 0.97, "", transform=axes[0].transAxes, fontsize=9, va="top", animated=True)
    if title:
        fig.suptitle(textwrap.fill(title, width=int(width * 10.5), break_on_hyphens=False), fontsize=9)
    keys = ["past", "generated", "target"] + (["truth"] if len(rows) > 1 else [])
    fig.legend(handles=[Line2D([], [], color=COLOURS[k], linewidth=2.5, label=LABELS[k]) for k in keys],
               loc="lower center", ncol=len(keys), frameon=False, fontsize=7)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)

    images = []
    for f in range(len(phases)):
        fig.canvas.restore_region(background)
        c = COLOURS[phases[f]]
        for g, (side, top) in zip(ghosts, proj[1:]):
            g[0].set_segments(_segments(side[f], parents))
            g[1].set_segments(_segments(top[f], parents))
            for art in g:
                art.axes.draw_artist(art)
        for ax_i, bone in enumerate(bones):
            bone.set_segments(_segments(proj[0][ax_i][f], parents))
            bone.set_color(c)
            bone.axes.draw_artist(bone)
        text.set_text(f"frame {f:2d}: {phases[f]}")
        text.set_color(c)
        axes[0].draw_artist(text)
        images.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    # One palette for all frames (from the first, middle and last), no dithering.
    sample = Image.fromarray(np.concatenate([images[0], images[len(images) // 2], images[-1]], axis=0))
    palette = sample.quantize(colors=64, method=Image.Quantize.MEDIANCUT)
    images = [Image.fromarray(im).quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    step = 1000.0 / fps
    durations = [int(round(step))] * len(images)
    durations[0] += int(hold * 1000)
    durations[-1] += int(hold * 1000)
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0)
    atomic_write_bytes(path, buf.getvalue())
    return path
