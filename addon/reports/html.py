"""One self-contained HTML page per run: tables plus PNG plots embedded as base64 data URIs.

Loaders read the run's outputs (a ``track`` folder, ``recognize`` intervals, an evaluation's
confusion matrix, ``segment --json``, a synth ground truth) and raise :class:`InputError`
naming the file at fault; :func:`build_report` turns whatever was given into sections.
"""

import base64
import csv
import html
import json
from pathlib import Path

import numpy as np

from ..body.errors import InputError
from ..body.fileio import write_text_atomic
from ..body.intervals import Interval, intervals_from_labels
from ..tracking.review import FLAG_ARRAYS, LOW_SURVIVAL, REASONS, saved_track_flags
from . import plots

STYLE = ("body{font-family:sans-serif;max-width:800px;margin:2em auto;color:#222}"
         "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}"
         "img{display:block;margin:1em 0;max-width:100%}")


def _read_json(path):
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("file not found", source=path) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"not a JSON file ({exc})", source=path) from None


def _intervals(document, path):
    try:
        return [Interval(str(d["label"]), int(d["start"]), int(d["end"]), float(d.get("confidence", 1.0)))
                for d in document["intervals"]]
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"malformed intervals ({exc!r})", source=path, where="intervals") from None


def load_track(folder):
    """A ``track --out`` folder → dict of its summary, arrays and per-joint spread (mm)."""
    folder = Path(folder)
    summary = _read_json(folder / "summary.json")
    try:
        with np.load(folder / "track.npz", allow_pickle=False) as data:
            arrays = {name: data[name] for name in ("poses", "joint_positions", "bone_lengths", "survival", "observed",
                                                    "mirrored_mass", "joint_names", "dof_names")}
            arrays |= {name: data[name] for name in (*FLAG_ARRAYS, "fit") if name in data}  # the review flags', fit
    except FileNotFoundError:
        raise InputError("file not found", source=folder / "track.npz") from None
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"not a track NPZ ({exc})", source=folder / "track.npz") from None
    spread_path = folder / "spread.csv"
    try:
        with open(spread_path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        joints = rows[0][2:]
        spread = np.array([[float(v) for v in row[2:]] for row in rows[1:]]).reshape(-1, len(joints))
    except FileNotFoundError:
        raise InputError("file not found", source=spread_path) from None
    except (OSError, IndexError, ValueError) as exc:
        raise InputError(f"malformed spread table ({exc})", source=spread_path) from None
    first = folder / "first_pose.json"  # a first pose estimated from the silhouettes (track without one)
    return {"summary": summary, "spread_mm": spread, "joints": joints, **arrays,
            **({"first_pose": _read_json(first)} if first.is_file() else {})}


def load_truth(folder):
    """A synth folder → its ground truth (joint positions, per-frame action labels)."""
    from ..tracking.synth import read_ground_truth

    return read_ground_truth(folder)


def load_recognition(path):
    """``recognize --out`` JSON → intervals (and the frame rate when it is given)."""
    document = _read_json(path)
    return {"intervals": _intervals(document, path), "fps": document.get("fps")}


def load_evaluation(path):
    """Evaluation JSON ``{classes, confusion[, overall, class_average]}`` → confusion matrix and accuracies."""
    document = _read_json(path)
    try:
        classes = [str(c) for c in document["classes"]]
        matrix = np.array(document["confusion"], dtype=int)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"malformed evaluation ({exc!r})", source=path) from None
    if matrix.shape != (len(classes), len(classes)):
        raise InputError(f"confusion shape {matrix.shape} does not match {len(classes)} classes", source=path,
                         where="confusion")
    return {"classes": classes, "confusion": matrix,
            "accuracies": {k: document[k] for k in ("overall", "class_average") if k in document}}


def load_segmentation(path):
    """``segment --json`` → intervals and the number of behaviours."""
    document = _read_json(path)
    intervals = _intervals(document, path)
    return {"intervals": intervals, "n_behaviours": document.get("n_behaviours", len({iv.label for iv in intervals}))}


def _image(png, alt):
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def _table(rows):
    return "<table>" + "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                               for k, v in rows) + "</table>"


def _frames_list(frames):
    return ", ".join(map(str, frames)) if frames else "none"


def _overview_section(sheet):
    return "\n".join([
        "<h2>Overview</h2>",
        "<p>Every camera (columns) at every few frames (rows): the tracked body's silhouette outlined in gold, "
        "its skeleton in white with the joints in magenta, the frame's mean joint error where ground truth exists, "
        "and a red border on the frames flagged for review.</p>",
        _image(plots.encode_png(sheet), "the tracked body over the footage")])


def _first_pose(track):
    """How the first pose was found: from the visual hull (where, how tall, facing), fitted to the
    keypoints (how many joints, where, facing, how close), or given."""
    first = track.get("first_pose")
    if first is None:
        return "given"
    if "joints_triangulated" in first:
        return (f"fitted to the keypoints of frame 0: {len(first['joints_triangulated'])} joints triangulated, at "
                f"({first['centre_m'][0]:.2f}, {first['centre_m'][1]:.2f}) m, facing {first['heading_deg']:.0f}°, "
                f"{first['keypoint_error_mm']:.0f} mm from the joints")
    return (f"estimated from the visual hull of frame 0: person {first['component']} of {first['people_found']} at "
            f"({first['centre_m'][0]:.2f}, {first['centre_m'][1]:.2f}) m, {first['height_m']:.2f} m tall, facing "
            f"{first['heading_deg']:.0f}°")


def _tracking_section(track, truth, fps):
    summary, frames = track["summary"], len(track["spread_mm"])
    flagged = saved_track_flags(track)
    parts = ["<h2>Tracking</h2>", _table([
        ("frames", frames), ("complete", summary.get("complete")),
        ("seconds per frame", f"{summary.get('seconds_per_frame', float('nan')):.3f}"),
        ("evaluations per frame", summary.get("evaluations_per_frame")),
        ("mean spread (mm)", f"{track['spread_mm'].mean():.1f}"), ("first pose", _first_pose(track))]
        + [(f"frames flagged: {text}", _frames_list(flagged[reason])) for reason, text in REASONS.items()])]
    if truth is not None:
        if truth.joint_positions[:frames].shape != track["joint_positions"].shape:
            raise InputError(f"{len(truth.joint_positions)} frames × {len(truth.joint_names)} joints do not cover "
                             f"the track's {track['joint_positions'].shape[:2]}", source="ground truth")
        errors = 1000 * np.linalg.norm(track["joint_positions"] - truth.joint_positions[:frames], axis=-1)
        any_flagged = sorted({f for found in flagged.values() for f in found})
        parts += [f"<h3>Tracking error</h3><p>Mean joint error {errors.mean():.1f} mm; frames flagged for review "
                  "are shaded.</p>",
                  _image(plots.time_series({"mean over joints": errors.mean(1), "worst joint": errors.max(1)},
                                           "joint error against the ground truth", "joint error (mm)",
                                           flagged=any_flagged, fps=fps), "tracking error over time")]
    survival = track["survival"]
    parts += ["<h3>Uncertainty</h3><p>The posterior's spread per joint: bright joints are poorly constrained.</p>",
              _image(plots.heat_map(track["spread_mm"].T, track["joints"], "particle spread per joint",
                                    "spread (mm)"), "per-joint uncertainty over time"),
              "<h3>Survival rates</h3><p>The share of particles carrying the weight after each layer's "
              f"resampling; below {LOW_SURVIVAL:g} the frame is flagged for review.</p>",
              _image(plots.small_multiples({f"layer {k + 1}": survival[:, k] for k in range(survival.shape[1])},
                                           "survival rate per layer", "survival rate",
                                           references=[(LOW_SURVIVAL, f"review below {LOW_SURVIVAL:g}",
                                                        plots.REVIEW_COLOUR)]), "survival rates over time")]
    return "\n".join(parts)


def _truth_intervals(truth):
    return intervals_from_labels(truth.labels) if truth is not None else None


def _timeline_section(recognition, segmentation, truth_intervals, fps):
    strips = {}
    if truth_intervals is not None:
        strips["true action"] = truth_intervals
    if recognition is not None:
        strips["recognised action"] = recognition["intervals"]
    if segmentation is not None:
        strips["behaviour"] = segmentation["intervals"]
    frames = max((iv.end for strip in strips.values() for iv in strip), default=1)
    return "\n".join(["<h2>Timeline</h2><p>Actions and behaviours over the take; the opacity of a recognised "
                      "interval is its confidence.</p>",
                      _image(plots.timeline(strips, frames, "actions and behaviours", fps=fps), "timeline")])


def _recognition_section(recognition, evaluation, truth_intervals):
    parts = []
    if recognition is not None:
        rows = [("intervals", len(recognition["intervals"]))]
        if truth_intervals is not None:
            frames = max(iv.end for iv in truth_intervals)
            predicted, truth = np.full(frames, None, object), np.full(frames, None, object)
            for target, intervals in ((predicted, recognition["intervals"]), (truth, truth_intervals)):
                for iv in intervals:
                    target[iv.start:min(iv.end, frames)] = iv.label
            rows.append(("frames agreeing with ground truth", f"{np.mean(predicted == truth):.1%}"))
        parts += ["<h2>Recognition</h2>", _table(rows)]
    if evaluation is not None:
        accuracies = [(f"{k.replace('_', ' ')} accuracy", f"{v:.1%}") for k, v in evaluation["accuracies"].items()]
        parts += ["<h3>Confusion matrix</h3><p>Rows: truth; columns: prediction.</p>",
                  _table(accuracies) if accuracies else "",
                  _image(plots.confusion(evaluation["confusion"], evaluation["classes"]), "confusion matrix")]
    return "\n".join(parts)


def build_report(title, track=None, truth=None, recognition=None, evaluation=None, segmentation=None, sheet=None):
    """The HTML page for whatever loaded inputs are given (None: section left out); ``sheet``: the
    contact sheet of :func:`addon.reports.overlays.track_overlays` (BGR), shown first."""
    truth_intervals = _truth_intervals(truth)
    fps = truth.fps if truth is not None else (recognition or {}).get("fps")
    sections = []
    if sheet is not None:
        sections.append(_overview_section(sheet))
    if track is not None:
        sections.append(_tracking_section(track, truth, fps))
    if recognition is not None or segmentation is not None:
        sections.append(_timeline_section(recognition, segmentation, truth_intervals, fps))
    if recognition is not None or evaluation is not None:
        sections.append(_recognition_section(recognition, evaluation, truth_intervals))
    if segmentation is not None:
        sections.append("<h2>Segmentation</h2>" + _table([("behaviours", segmentation["n_behaviours"]),
                                                          ("intervals", len(segmentation["intervals"]))]))
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>\n<h1>{html.escape(title)}</h1>\n" + "\n".join(sections)
            + "\n</body></html>\n")


def write_report(path, title, track=None, truth=None, recognition=None, evaluation=None, segmentation=None,
                 overlay=None):
    """Load the given inputs (paths), build the page and write it atomically; returns the path.

    ``overlay`` (with ``track``): the keywords of :func:`addon.reports.overlays.track_overlays` past
    the track and the truth — ``footage_dir`` and ``rig`` at least — for the contact sheet on top.
    """
    from .overlays import track_overlays

    loaded = {"track": load_track(track) if track else None, "truth": load_truth(truth) if truth else None,
              "recognition": load_recognition(recognition) if recognition else None,
              "evaluation": load_evaluation(evaluation) if evaluation else None,
              "segmentation": load_segmentation(segmentation) if segmentation else None}
    sheet = None
    if overlay is not None and loaded["track"] is not None:
        fps = {"fps": loaded["truth"].fps} if loaded["truth"] is not None else {}
        sheet, _ = track_overlays(loaded["track"], truth=loaded["truth"], **(fps | overlay))
    write_text_atomic(path, build_report(title, sheet=sheet, **loaded))
    return path
