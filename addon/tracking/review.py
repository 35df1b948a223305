"""Frames of a track that deserve a second look, and the heat scale of the per-joint spread.

A frame is flagged for review when no view showed any foreground (the prediction was kept), when
the posterior keeps a left/right-swapped mode (:attr:`TrackResult.bimodal`), or when a layer's
survival rate (eq. 3.10) fell below :data:`LOW_SURVIVAL` — few particles carried the weight.
The survival-adapted presets anneal every layer to a survival target of 0.3 or 0.5 (§3.4.3),
so there the last flag fires only where no annealing exponent reached the target; with SIR or a
fixed schedule it marks the frames the filter nearly collapsed on. With recovery
(:mod:`addon.tracking.recovery`) the frames judged lost and those re-initialised from the visual
hull are flagged too.

The *ambiguous* flag (issue 18, item 4) checks each frame's estimate against the poses the
silhouettes can hardly tell from it (:mod:`addon.tracking.ambiguity`: the arms exchanged, the legs
exchanged, the whole body turned front to back), with the frame's own likelihood: it fires where
the alternatives' expected joint shift Σ_h w_h max_j d_hj exceeds :data:`AMBIGUOUS_MM` — an
alternative about as good as the estimate puts some joint as far away as the error the issue
counts as a bad frame.  The same alternatives widen the per-joint spread
(``sqrt(s² + Σ_h w_h d_h²)``), so the bone colours of such a frame turn red where a confident
posterior around the wrong optimum kept them blue.  Measured on benchmarks/bench_mismatch.py
(tall-broad subject, noisy, 320 px, 30 frames): on the twist the posterior spread fell as the
error rose (r −0.28 capsule model) and the arms' exchange cost 4–10 % more than the estimate on
exactly the frames 69–99 mm off (≥ 12 % elsewhere); with the mesh (fast renderer) its frames
over 100 mm had margins of 1–5 %.  The turned body never came near (its cost 2–5× the estimate's; even the
truth turned costs 3–6× the truth on clean silhouettes: four ring views see front from back at
this size); it stays in the batch at the price of one pose.

The *uncovered* flag catches the wrong optimum that is no exchange: with the mesh model the
jumping jacks' arms stayed down while the subject raised them (errors growing to 274 mm, the
posterior spread 27–63 mm).  The foreground the estimate leaves uncovered, opened by 1 % of the
width so the slivers of a broader body vanish (:func:`addon.tracking.ambiguity.uncovered_share`),
rose from 0.01–0.06 of a view's foreground to 0.13–0.22 on its frames over 100 mm (r 0.94 with
the error); on the three capsule takes tracked within 100 mm it stayed ≤ 0.099 (twist), ≤ 0.094
(arm circles), ≤ 0.081 (jumping jacks).  Hence :data:`UNCOVERED_SHARE` 0.1, about an arm's
share of a silhouette; the margin to the good frames is thin (0.099 on a 28 mm twist frame,
where a noise blob survived the opening).  Unopened, the uncovered share did not separate (r
0.56 / −0.2 on the twist / jumping jacks), nor did the model drawn outside the foreground.

The *jump* flag watches the track itself, for the confident wrong track that the posterior's own
spread does not show: a joint that moved more than :data:`JUMP_M` since the previous frame (9 m/s
at 30 fps: a limb that changed sides or a break, not a motion).  The fit ratio
(:func:`fit_ratio`, the estimate's cost over its first frames') is reported by
benchmarks/bench_mismatch.py but raises no flag: at 1.2× it fired on 7 of 20 frames of a track
whose worst frame was 49 mm off, and caught none of the frames over 100 mm.
"""

import numpy as np

from .track import BIMODAL_MASS

LOW_SURVIVAL = 0.1
REFERENCE_FRAMES = 5
JUMP_M = 0.3
AMBIGUOUS_MM = 100.0
UNCOVERED_SHARE = 0.1
REASONS = {"unobserved": "no foreground in any view",
           "bimodal": "left/right ambiguity",
           "low_survival": f"survival rate below {LOW_SURVIVAL:g}",
           "jump": f"a joint jumped over {100 * JUMP_M:g} cm in one frame",
           "ambiguous": f"an exchanged or turned pose explains the views about as well, {AMBIGUOUS_MM:g} mm away",
           "uncovered": f"over {100 * UNCOVERED_SHARE:g} % of a view's foreground left uncovered by the model",
           "lost": "track lost (cost jump, model outside the visual hull or survival collapse)",
           "recovered": "re-initialised from the visual hull"}

# heat scale stops: (position 0–1, RGB): blue (certain) → cyan → green → yellow → red (uncertain)
HEAT_STOPS = ((0.0, (0.10, 0.25, 1.00)), (0.25, (0.00, 0.80, 1.00)), (0.5, (0.15, 0.90, 0.20)),
              (0.75, (1.00, 0.85, 0.00)), (1.0, (1.00, 0.10, 0.05)))


def review_frames(observed, mirrored_mass, survival, lost=None, recovered=None, joints=None, shift_mm=None,
                  uncovered=None):
    """0-based frame indices per reason of :data:`REASONS` for the frames done (arrays of length T;
    ``survival`` T×L; ``lost``, ``recovered``: a run's recovery records, None without recovery;
    ``joints`` (T×J×3, m) the estimates' joint positions, None for a track saved without them;
    ``shift_mm`` (T) the competing hypotheses' weighted shift and ``uncovered`` (T) the share of a
    view's foreground left uncovered, None for a track without the check)."""
    observed = np.asarray(observed, dtype=bool)
    survival = np.asarray(survival, dtype=float).reshape(len(observed), -1)
    return {"unobserved": np.flatnonzero(~observed).tolist(),
            "bimodal": np.flatnonzero(np.asarray(mirrored_mass) >= BIMODAL_MASS).tolist(),
            "low_survival": np.flatnonzero(observed & (survival.min(axis=1, initial=1.0) < LOW_SURVIVAL)).tolist(),
            "jump": [] if joints is None else jump_frames(joints, observed).tolist(),
            "ambiguous": [] if shift_mm is None else np.flatnonzero(
                observed & (np.asarray(shift_mm, dtype=float) > AMBIGUOUS_MM)).tolist(),
            "uncovered": [] if uncovered is None else np.flatnonzero(
                observed & (np.nan_to_num(np.asarray(uncovered, dtype=float)) > UNCOVERED_SHARE)).tolist(),
            "lost": [] if lost is None else np.flatnonzero(lost).tolist(),
            "recovered": [] if recovered is None else np.flatnonzero(recovered).tolist()}


FLAG_ARRAYS = ("lost", "recovered", "joint_positions", "hypothesis_shift_mm", "uncovered_share")


def saved_track_flags(track):
    """:func:`review_frames` of a saved track (``track.npz`` arrays as a dict; older tracks lack the
    recovery records, joints and hypothesis shifts)."""
    return _flags(track.get, len(track["spread_mm"]))


def track_flags(result):
    """:func:`review_frames` of a :class:`addon.tracking.track.TrackResult`'s frames done."""
    return _flags(lambda name: getattr(result, name), result.frames)


def _flags(get, frames):
    """:func:`review_frames` of the first ``frames`` frames of the arrays ``get(name)`` gives (None: absent)."""
    arrays = {name: get(name) for name in ("observed", "mirrored_mass", "survival", *FLAG_ARRAYS)}
    return review_frames(*(None if array is None else array[:frames] for array in arrays.values()))


def fit_ratio(fit, observed):
    """Each frame's fit over the median fit of the first :data:`REFERENCE_FRAMES` observed frames (T; NaN
    where unobserved or before any reference)."""
    fit = np.asarray(fit, dtype=float)
    usable = np.asarray(observed, dtype=bool) & np.isfinite(fit)
    first = np.flatnonzero(usable)[:REFERENCE_FRAMES]
    if not len(first):
        return np.full(len(fit), np.nan)
    return np.where(usable, fit / max(float(np.median(fit[first])), 1e-12), np.nan)


def jump_frames(joints, observed):
    """Frames where some joint moved over :data:`JUMP_M` from the previous observed frame."""
    joints = np.asarray(joints, dtype=float)
    seen = np.flatnonzero(np.asarray(observed, dtype=bool))
    if len(seen) < 2:
        return np.array([], dtype=int)
    step = np.linalg.norm(joints[seen[1:]] - joints[seen[:-1]], axis=-1).max(axis=1)
    return seen[1:][step > JUMP_M]


def heat_colours(spread_mm, low_mm, high_mm):
    """RGB (…×3, 0–1) of spreads (mm) on the heat scale: ``low_mm`` and below blue, ``high_mm`` and above red."""
    span = max(float(high_mm) - float(low_mm), 1e-9)
    x = np.clip((np.asarray(spread_mm, dtype=float) - low_mm) / span, 0.0, 1.0)
    positions = [p for p, _ in HEAT_STOPS]
    return np.stack([np.interp(x, positions, [rgb[k] for _, rgb in HEAT_STOPS]) for k in range(3)], axis=-1)
