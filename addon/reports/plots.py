"""PNG figures for reports: plots drawn with matplotlib (Agg), contact sheets with OpenCV.

Every plot is a fixed-size figure (pixels at :data:`DPI`) saved without a timestamp or software
tag, so the same inputs give the same bytes.  Plots carry axis titles with units; several
series of one kind are small multiples (one panel each) rather than overlaid curves.
"""

import io

import cv2
import numpy as np
from matplotlib import colormaps
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

from ..body.errors import InputError

DPI = 100
PNG_METADATA = {"Software": None}
FONT = cv2.FONT_HERSHEY_SIMPLEX
BLACK = (0, 0, 0)
REVIEW_COLOUR = "#d62728"
LEGEND_COLUMNS = 5
STYLE = {"font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8,
         "xtick.labelsize": 8, "ytick.labelsize": 8}


def encode_png(image):
    """An image (H×W×3 uint8, BGR) → PNG bytes."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise InputError("cannot encode the PNG", source="report")
    return data.tobytes()


def _figure(width, height, rows=1, columns=1, **subplots):
    """A ``width``×``height`` px figure with a constrained layout and its axes grid."""
    figure = Figure(figsize=(width / DPI, height / DPI), dpi=DPI, layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False, **subplots)
    return figure, axes


def _png(figure):
    """The figure as PNG bytes: fixed DPI, no metadata that changes between runs."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI, metadata=PNG_METADATA)
    return buffer.getvalue()


def _shade_frames(ax, frames, label="flagged for review"):
    """Shade single frames (0-based) as one-frame spans; one legend entry."""
    for k, frame in enumerate(frames):
        ax.axvspan(frame - 0.5, frame + 0.5, color=REVIEW_COLOUR, alpha=0.15, lw=0, label=label if k == 0 else None)


def _seconds_axis(ax, fps):
    if fps:
        top = ax.secondary_xaxis("top", functions=(lambda f: f / fps, lambda s: s * fps))
        top.set_xlabel("time (s)")


def time_series(series, title, ylabel, xlabel="frame", flagged=(), fps=None, width=720, height=300):
    """Lines over frames: ``series`` maps a name to a (T,) array (NaN leaves a gap); ``flagged``
    frames are shaded."""
    figure, axes = _figure(width, height)
    ax = axes[0, 0]
    for name, values in series.items():
        values = np.asarray(values, float)
        ax.plot(np.arange(len(values)), values, lw=1.5, label=str(name))
    _shade_frames(ax, flagged)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.set_ylim(bottom=0)
    ax.margins(x=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", ncols=len(series) + bool(len(flagged)))
    _seconds_axis(ax, fps)
    return _png(figure)


def small_multiples(series, title, ylabel, references=(), ylim=(0.0, 1.0), xlabel="frame", width=720, panel_height=110,
                    columns=2):
    """One panel per series (shared axes) instead of overlaid curves; ``references`` are
    ``(value, label, colour)`` horizontal lines drawn in every panel."""
    names = list(series)
    rows = -(-len(names) // columns)
    figure, axes = _figure(width, 60 + rows * panel_height, rows, columns, sharex=True, sharey=True)
    for k, ax in enumerate(axes.ravel()):
        if k >= len(names):
            ax.set_visible(False)
            continue
        values = np.asarray(series[names[k]], float)
        ax.plot(np.arange(len(values)), values, lw=1.2, color="#1f77b4")
        for value, label, colour in references:
            ax.axhline(value, color=colour, lw=1, ls="--", label=label)
        ax.set_title(str(names[k]), loc="left", pad=2)
        ax.set_ylim(*ylim)
        ax.margins(x=0)
        ax.grid(alpha=0.3)
    for k in range(len(names), rows * columns):  # a bottom panel left empty: ticks on the one above it
        axes[k // columns - 1, k % columns].xaxis.set_tick_params(labelbottom=True)
    figure.supxlabel(xlabel, fontsize=9)
    figure.supylabel(ylabel, fontsize=9)
    if references:
        figure.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside upper right", ncols=len(references))
    figure.suptitle(title)
    return _png(figure)


def heat_map(matrix, row_names, title, unit, xlabel="frame", row_height=16, width=720):
    """Rows × frames as colour (viridis), with a colour bar in ``unit``."""
    matrix = np.asarray(matrix, float)
    figure, axes = _figure(width, 90 + len(row_names) * row_height)
    ax = axes[0, 0]
    image = ax.imshow(matrix, aspect="auto", interpolation="nearest", cmap="viridis",
                      extent=(-0.5, matrix.shape[1] - 0.5, len(row_names) - 0.5, -0.5))
    ax.set_yticks(range(len(row_names)), [str(n) for n in row_names])
    ax.set(title=title, xlabel=xlabel)
    figure.colorbar(image, ax=ax, label=unit, pad=0.01)
    return _png(figure)


def confusion(matrix, names, unit="frames", size=None):
    """A confusion matrix (rows: truth, columns: prediction) with its counts written in the cells."""
    matrix = np.asarray(matrix)
    size = size or 200 + 45 * len(names)
    figure, axes = _figure(size + 90, size)
    ax = axes[0, 0]
    image = ax.imshow(matrix, cmap="Blues", vmin=0)
    ticks = range(len(names))
    ax.set_xticks(ticks, [str(n) for n in names], rotation=45, ha="right", rotation_mode="anchor")
    ax.set_yticks(ticks, [str(n) for n in names])
    high = matrix.max() if matrix.size else 0
    for (i, j), value in np.ndenumerate(matrix):
        ax.text(j, i, str(value), ha="center", va="center", color="white" if value > high / 2 else "black")
    ax.set(title="confusion matrix", xlabel="predicted action", ylabel="true action")
    figure.colorbar(image, ax=ax, label=unit, shrink=0.8, ticks=MaxNLocator(integer=True))
    return _png(figure)


def label_colours(labels):
    """A distinct RGB colour (0–1) per label, in the given order (tab10, then tab20's light shades)."""
    palette = list(colormaps["tab10"].colors) + list(colormaps["tab20"].colors[1::2])
    return {label: to_rgb(palette[k % len(palette)]) for k, label in enumerate(labels)}


def timeline(strips, frames, title, fps=None, width=720, strip_height=34):
    """Interval strips over frames: ``strips`` maps a row name to intervals (top to bottom); each
    interval's opacity is its confidence, a legend gives the labels."""
    names = list(strips)
    labels = list(dict.fromkeys(label for intervals in strips.values()  # rows' labels together (actions, behaviours)
                                for label in sorted({iv.label for iv in intervals})))
    colours = label_colours(labels)
    legend_rows = -(-(len(labels) + 2) // LEGEND_COLUMNS)
    figure, axes = _figure(width, 110 + strip_height * len(names) + 20 * legend_rows)
    ax = axes[0, 0]
    for row, name in enumerate(names):
        for iv in strips[name]:
            ax.broken_barh([(iv.start - 0.5, iv.end - iv.start)], (row - 0.4, 0.8), color=colours[iv.label],
                           alpha=0.25 + 0.75 * float(np.clip(iv.confidence, 0, 1)), lw=0)
    ax.set_yticks(range(len(names)), names)
    ax.set_ylim(len(names) - 0.5, -0.5)
    ax.set_xlim(-0.5, frames - 0.5)
    ax.set(title=title, xlabel="frame")
    ax.grid(axis="x", alpha=0.3)
    _seconds_axis(ax, fps)
    handles = [Patch(color=colours[label], label=label) for label in labels]
    handles += [Patch(color="0.3", alpha=alpha, label=f"confidence {value}") for value, alpha in
                (("0.2", 0.4), ("1.0", 1.0))]
    figure.legend(handles=handles, loc="outside lower center", ncols=LEGEND_COLUMNS, frameon=False)
    return _png(figure)


def sheet(cells, row_labels, column_labels):
    """A contact sheet (BGR): rows × columns of equal-size BGR images, labels above the columns and
    left of the rows."""
    if not cells or not cells[0]:
        raise InputError("a contact sheet needs at least one image", source="contact sheet")
    cell_height, cell_width = cells[0][0].shape[:2]
    left, top, gap = 96, 24, 4
    out = np.full((top + len(cells) * (cell_height + gap), left + len(cells[0]) * (cell_width + gap), 3), 255,
                  np.uint8)
    for c, label in enumerate(column_labels):
        cv2.putText(out, str(label), (left + c * (cell_width + gap) + 4, 17), FONT, 0.5, BLACK, 1, cv2.LINE_AA)
    for r, row in enumerate(cells):
        y = top + r * (cell_height + gap)
        cv2.putText(out, str(row_labels[r]), (4, y + cell_height // 2), FONT, 0.5, BLACK, 1, cv2.LINE_AA)
        for c, image in enumerate(row):
            x = left + c * (cell_width + gap)
            out[y:y + cell_height, x:x + cell_width] = image
    return out


def overlay_sheet(cells, row_labels, column_labels, cell_width=200, colour=(255, 200, 0)):
    """A contact sheet (BGR image): rows × columns of RGB images with a mask tinted over each.

    ``cells[r][c]`` is ``(rgb, mask)`` (mask H×W bool at any size, or None); the image is
    dimmed where the mask is off, tinted with ``colour`` (BGR) where it is on, and its mask
    outline drawn, so both a missing limb and a ghost show. Labels go above the columns and
    left of the rows.
    """
    if not cells or not cells[0]:
        raise InputError("a contact sheet needs at least one image", source="contact sheet")
    first = cells[0][0][0]
    cell_height = max(1, round(cell_width * first.shape[0] / first.shape[1]))
    images = []
    for row in cells:
        images.append([])
        for rgb, mask in row:
            image = cv2.resize(cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR), (cell_width, cell_height),
                               interpolation=cv2.INTER_AREA)
            if mask is not None:
                on = cv2.resize(np.asarray(mask, np.uint8), (cell_width, cell_height),
                                interpolation=cv2.INTER_NEAREST).astype(bool)
                tinted = (0.5 * image + 0.5 * np.array(colour)).astype(np.uint8)
                image = np.where(on[..., None], tinted, image // 2)
                contours, _ = cv2.findContours(on.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                cv2.drawContours(image, contours, -1, colour, 1)
            images[-1].append(image)
    return sheet(images, row_labels, column_labels)
