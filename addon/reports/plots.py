"""PNG figures for reports, drawn with OpenCV and returned as PNG bytes.

Bar charts and confusion matrices reuse :mod:`addon.recognition.evaluation`'s figures; time
series, heat maps and interval timelines are drawn here.
"""

import cv2
import numpy as np

from ..body.errors import InputError
from ..recognition import evaluation

FONT = cv2.FONT_HERSHEY_SIMPLEX
BLACK = (0, 0, 0)


def encode_png(image):
    """An image (H×W×3 uint8) → PNG bytes."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise InputError("cannot encode the PNG", source="report")
    return data.tobytes()


def bars(names, values, title):
    return encode_png(evaluation.bars_image(names, values, title))


def confusion(matrix, names):
    return encode_png(evaluation.confusion_image(matrix, names))


def _frame_ticks(img, frames, left, right, bottom):
    for frame in np.unique(np.linspace(0, frames - 1, min(frames, 6)).round().astype(int)):
        x = int(left + frame / max(frames - 1, 1) * (right - left))
        cv2.line(img, (x, bottom), (x, bottom + 4), BLACK, 1)
        cv2.putText(img, str(frame), (x - 6, bottom + 18), FONT, 0.4, BLACK, 1)


def time_series(series, title, ylabel, width=640, height=320):
    """Lines over frames: ``series`` maps a name to a (T,) array (NaN leaves a gap)."""
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 60, width - 130, 40, height - 40
    values = np.concatenate([np.asarray(v, float).ravel() for v in series.values()])
    finite = values[np.isfinite(values)]
    y_hi = float(finite.max()) * 1.05 if finite.size and finite.max() > 0 else 1.0
    frames = max(len(v) for v in series.values())
    cv2.rectangle(img, (left, top), (right, bottom), BLACK, 1)
    for value in np.linspace(0, y_hi, 5):
        y = int(bottom - value / y_hi * (bottom - top))
        cv2.putText(img, f"{value:.3g}", (5, y + 4), FONT, 0.4, BLACK, 1)
    _frame_ticks(img, frames, left, right, bottom)
    for k, (name, ys) in enumerate(series.items()):
        colour = _hue(k, len(series), brightness=190)
        ys = np.asarray(ys, float)
        xs = left + np.arange(len(ys)) / max(frames - 1, 1) * (right - left)
        points = np.stack([xs, bottom - np.nan_to_num(ys) / y_hi * (bottom - top)], 1).astype(np.int32)
        for run in np.split(np.arange(len(ys)), np.flatnonzero(~np.isfinite(ys)) + 1):
            run = run[np.isfinite(ys[run])]
            if len(run):
                cv2.polylines(img, [points[run]], False, colour, 2)
        cv2.putText(img, str(name)[:16], (right + 10, top + 15 + 18 * k), FONT, 0.4, colour, 1)
    cv2.putText(img, title, (left, 25), FONT, 0.55, BLACK, 1)
    cv2.putText(img, "frame", ((left + right) // 2 - 20, height - 5), FONT, 0.45, BLACK, 1)
    cv2.putText(img, ylabel, (5, top - 8), FONT, 0.4, BLACK, 1)
    return encode_png(img)


def heat_map(matrix, row_names, title, unit, row_height=14, width=720):
    """Rows × frames as colour (OpenCV's inferno map), with a colour-bar range in ``unit``."""
    matrix = np.asarray(matrix, float)
    rows, frames = matrix.shape
    left, top, right = 90, 40, width - 20
    bottom = top + rows * row_height
    img = np.full((bottom + 40, width, 3), 255, np.uint8)
    lo, hi = float(np.nanmin(matrix)), float(np.nanmax(matrix))
    scaled = np.round(255 * (matrix - lo) / max(hi - lo, 1e-12)).astype(np.uint8)
    colours = cv2.applyColorMap(scaled, cv2.COLORMAP_INFERNO)
    img[top:bottom, left:right] = cv2.resize(colours, (right - left, bottom - top), interpolation=cv2.INTER_NEAREST)
    for i, name in enumerate(row_names):
        cv2.putText(img, str(name)[:12], (5, top + i * row_height + row_height - 3), FONT, 0.35, BLACK, 1)
    _frame_ticks(img, frames, left, right, bottom)
    cv2.putText(img, f"{title} ({lo:.3g}-{hi:.3g} {unit}, dark to bright)", (left, 25), FONT, 0.5, BLACK, 1)
    return encode_png(img)


def _hue(index, count, saturation=170, brightness=230):
    """The BGR colour ``index`` of ``count`` spread around the hue circle."""
    hsv = np.array([[[180 * index // max(count, 1), saturation, brightness]]], np.uint8)
    return tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])


def label_colour(label, labels):
    """A distinct BGR colour for each of the sorted ``labels``."""
    return _hue(sorted(labels).index(label), len(labels))


def timeline(strips, frames, title, strip_height=26, width=720):
    """Interval strips over frames: ``strips`` maps a row name to intervals; a legend per label."""
    labels = sorted({iv.label for intervals in strips.values() for iv in intervals})
    left, top, right = 110, 40, width - 20
    bottom = top + len(strips) * (strip_height + 6)
    legend_rows = (len(labels) + 3) // 4
    img = np.full((bottom + 40 + 20 * legend_rows, width, 3), 255, np.uint8)
    scale = (right - left) / max(frames, 1)
    for row, (name, intervals) in enumerate(strips.items()):
        y = top + row * (strip_height + 6)
        cv2.rectangle(img, (left, y), (right, y + strip_height), (220, 220, 220), -1)
        for iv in intervals:
            x0, x1 = int(left + iv.start * scale), int(left + min(iv.end, frames) * scale)
            cv2.rectangle(img, (x0, y), (max(x1 - 1, x0), y + strip_height), label_colour(iv.label, labels), -1)
        cv2.putText(img, str(name)[:14], (5, y + strip_height // 2 + 4), FONT, 0.4, BLACK, 1)
    _frame_ticks(img, frames + 1, left, right, bottom)  # interval ends are exclusive: the edge is `frames`
    for k, label in enumerate(labels):
        x, y = left + (k % 4) * 150, bottom + 40 + 20 * (k // 4)
        cv2.rectangle(img, (x, y - 11), (x + 14, y + 1), label_colour(label, labels), -1)
        cv2.putText(img, str(label)[:18], (x + 20, y), FONT, 0.4, BLACK, 1)
    cv2.putText(img, title, (left, 25), FONT, 0.55, BLACK, 1)
    return encode_png(img)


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
    left, top, gap = 96, 24, 4
    sheet = np.full((top + len(cells) * (cell_height + gap), left + len(cells[0]) * (cell_width + gap), 3), 255,
                    np.uint8)
    for c, label in enumerate(column_labels):
        cv2.putText(sheet, str(label), (left + c * (cell_width + gap) + 4, 17), FONT, 0.5, BLACK, 1)
    for r, row in enumerate(cells):
        y = top + r * (cell_height + gap)
        cv2.putText(sheet, str(row_labels[r]), (4, y + cell_height // 2), FONT, 0.5, BLACK, 1)
        for c, (rgb, mask) in enumerate(row):
            x = left + c * (cell_width + gap)
            image = cv2.resize(cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR), (cell_width, cell_height),
                               interpolation=cv2.INTER_AREA)
            if mask is not None:
                on = cv2.resize(np.asarray(mask, np.uint8), (cell_width, cell_height),
                                interpolation=cv2.INTER_NEAREST).astype(bool)
                tinted = (0.5 * image + 0.5 * np.array(colour)).astype(np.uint8)
                image = np.where(on[..., None], tinted, image // 2)
                contours, _ = cv2.findContours(on.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                cv2.drawContours(image, contours, -1, colour, 1)
            sheet[y:y + cell_height, x:x + cell_width] = image
    return sheet
