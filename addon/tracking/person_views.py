"""Learned person masks and keypoints of one target person in every view (issue 16 item 9, issue 23).

Background subtraction needs a plate free of people, which real footage often lacks (people stand
in every frame; the target dances on one spot). A learned person model needs none: per view and
frame, MediaPipe Pose (the optional extra ``articula[keypoints]``; the model inside the wheel)
gives one person's 2D joints and a soft mask of that person.

A pose model gives *one* person per image, and in a crowded view that may be someone else.
:class:`TargetPerson` keeps every view on the same person through the calibration:

1. the first frame is detected in the whole images; the views whose joints triangulate together
   (:func:`addon.tracking.keypoints.triangulate`, pairwise consensus) are the target, the largest
   agreeing group of views wins;
2. every view that saw someone else is searched again inside the box of the target's triangulated
   joints projected into it;
3. later frames search each view only inside the box of the previous frame's joints (with a margin
   for motion), and a view whose joints do not agree with the others is searched in the whole image
   and then in the box again.

A view where the target is not found in a frame is filled from the other views (:func:`filled_mask`)
or else keeps its last mask (both are counted). The masks,
resized to each camera's tracking size and cleaned, are the silhouettes; the joints are a
keypoint file's content (:mod:`addon.tracking.keypoint_io`) at the footage's size.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..body.errors import InputError
from .hull import carve, inside_hull
from .keypoints import (
    JOINT_INDEX,
    JOINTS,
    MIRROR,
    _pose_class,
    fix_swaps,
    joints_from_landmarks,
    triangulate,
)
from .observations import RunningGaussianBackground, clean, stack_views

MASK_THRESHOLD = 0.5  # MediaPipe's segmentation is a probability; above this is the person
BOX_MARGIN = 0.35  # of the box's larger side, added around the projected joints for the next frame's search
MIN_BOX = 96  # pixels: the smallest search box side
AGREEMENT = 0.5  # a view is on the target when this share of its confident joints are triangulation inliers
MIN_JOINTS = 6  # triangulated joints needed to place the target in the other views
BAND_M = 0.15  # metres: a mask keeps what lies this close to the target's limbs and torso (others cut off)
HEAD_M = 0.2  # metres: and this close to the head and the feet
BONES = (("lshoulder", "lelbow"), ("lelbow", "lwrist"), ("lwrist", "lhand"), ("rshoulder", "relbow"),
         ("relbow", "rwrist"), ("rwrist", "rhand"), ("lhip", "lknee"), ("lknee", "lankle"), ("rhip", "rknee"),
         ("rknee", "rankle"), ("head", "lshoulder"), ("head", "rshoulder"))
DETECTOR = "mediapipe-pose 0.10.14 complexity 1 segmentation"
CARVE_VOXEL = 0.03  # metres: the voxel of the cross-view check
CARVE_MARGIN = 0.35  # metres: the target's box (its joints' extent) grown by this for the check
CORE_M = 0.05  # metres: voxels this close to the target's bones (inside its limbs) may be missed by one view (a lost hand)
FILL_SHARE = 0.25  # a lost view's mask is filled from the other views when it covers this share of the hull's projection


class MediaPipePerson:
    """One person's joints (J×2 pixels), confidences (J) and mask (H×W float, or None) in an RGB
    image, or inside a box ``(x0, y0, x1, y1)`` of it, by MediaPipe Pose with segmentation."""

    def __init__(self):
        self._pose_type, self._pose = _pose_class(), None

    def __call__(self, image, box=None):
        if self._pose is None:
            self._pose = self._pose_type(static_image_mode=True, model_complexity=1, enable_segmentation=True)
        height, width = image.shape[:2]
        x0, y0, x1, y1 = (0, 0, width, height) if box is None else box
        crop = np.ascontiguousarray(image[y0:y1, x0:x1], dtype=np.uint8)
        found = self._pose.process(crop)
        if found.pose_landmarks is None:
            return np.zeros((len(JOINTS), 2)), np.zeros(len(JOINTS)), None
        landmarks = [(p.x, p.y, p.z, p.visibility) for p in found.pose_landmarks.landmark]
        pixels, confidences = joints_from_landmarks(landmarks, crop.shape[1], crop.shape[0])
        pixels = pixels + [x0, y0]
        mask = None
        if found.segmentation_mask is not None:
            mask = np.zeros((height, width), np.float32)
            mask[y0:y1, x0:x1] = found.segmentation_mask
        return pixels, confidences, mask


@dataclass
class PersonFrame:
    """The target in one frame: joints per view (C×J×2, confidences C×J), masks (C×H×W float, None
    where not found), triangulated joints (J×3), per view whether it agreed with the others, and
    per view whether its mask was filled from the other views (:func:`filled_mask`)."""

    pixels: np.ndarray
    confidences: np.ndarray
    masks: list
    joints: np.ndarray
    agreed: np.ndarray
    searches: int
    filled: np.ndarray


def search_box(points, camera, margin=BOX_MARGIN, min_box=MIN_BOX):
    """The box (x0, y0, x1, y1) around 3D ``points`` (J×3, NaN ignored) projected into ``camera``,
    grown by ``margin`` of its larger side and clipped to the image; None when none projects in front."""
    points = points[np.isfinite(points).all(axis=1)]
    if not len(points):
        return None
    pixels, depth = camera.project_with_depth(points)
    pixels = pixels[depth > 0]
    if not len(pixels):
        return None
    lo, hi = pixels.min(axis=0), pixels.max(axis=0)
    side = max(float(np.max(hi - lo)), min_box)
    grow = margin * side + (side - (hi - lo)) / 2
    x0, y0 = np.floor(lo - grow).astype(int)
    x1, y1 = np.ceil(hi + grow).astype(int)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, camera.width), min(y1, camera.height)
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    return int(x0), int(y0), int(x1), int(y1)


def body_band(pixels, confidences, points, camera):
    """Where the person of a view's joints (J×2 pixels, confidences J) can be: within :data:`BAND_M`
    of its bones and torso and :data:`HEAD_M` of its head and feet, at the depth of its 3D joints
    (J×3) in ``camera``. An unsure joint is taken where its 3D joint projects; None when a joint is
    known neither way (the mask is then kept whole)."""
    finite = np.isfinite(points).all(axis=1)
    sure = confidences > 0.5
    if not np.all(sure | finite) or not finite.any():
        return None
    pixels = np.where(sure[:, None], pixels, camera.project(np.nan_to_num(points)))
    depth = np.median(camera.project_with_depth(points[finite])[1])
    if depth <= 0:
        return None
    per_metre = float(camera.K[0, 0]) / depth
    band, head = max(int(np.rint(BAND_M * per_metre)), 1), max(int(np.rint(HEAD_M * per_metre)), 1)
    out = np.zeros((camera.height, camera.width), np.uint8)
    at = {name: tuple(int(v) for v in np.rint(pixels[j])) for name, j in JOINT_INDEX.items()}
    for a, b in BONES:
        cv2.line(out, at[a], at[b], 1, 2 * band)
    torso = np.array([at["lshoulder"], at["rshoulder"], at["rhip"], at["lhip"]], np.int32)
    cv2.fillPoly(out, [cv2.convexHull(torso)], 1)
    cv2.polylines(out, [cv2.convexHull(torso)], True, 1, 2 * band)
    for name in ("head", "lankle", "rankle"):
        cv2.circle(out, at[name], head, 1, -1)
    return out > 0


def target_hull(masks, rig, points, voxel=CARVE_VOXEL):
    """The target's visual hull (N×3 voxel centres, metres), carved (:func:`addon.tracking.hull.carve`)
    from the views' fresh masks (C×H×W float, None where not fresh) inside the box of its joints
    ``points`` (J×3): strict — every fresh view must have foreground at a voxel — except within
    :data:`CORE_M` of the target's bones, where one view may miss it. None when fewer than three
    views are fresh, the joints are unknown or nothing is left."""
    fresh = [c for c, mask in enumerate(masks) if mask is not None]
    finite = points[np.isfinite(points).all(axis=1)]
    if len(fresh) < 3 or len(finite) < MIN_JOINTS:
        return None
    bounds = np.stack([finite.min(axis=0) - CARVE_MARGIN, finite.max(axis=0) + CARVE_MARGIN], axis=1)
    views = type(rig)([rig[c] for c in fresh])
    silhouettes = [masks[c] > MASK_THRESHOLD for c in fresh]
    loose = carve(silhouettes, views, bounds, voxel=voxel, coarse=3 * voxel, tolerance=1,
                  min_views=len(fresh) - 1).points
    kept = loose[inside_hull(loose, silhouettes, views, tolerance=0) | (_bone_distance(loose, points) <= CORE_M)]
    return kept if len(kept) else None


def hull_reach(camera, voxels, voxel=CARVE_VOXEL):
    """Where the hull's voxels (N×3) project in ``camera`` (H×W bool), each drawn at its footprint;
    None when none projects into the image."""
    pixels, depth = camera.project_with_depth(voxels)
    x, y = np.rint(pixels[:, 0]).astype(int), np.rint(pixels[:, 1]).astype(int)
    inside = (depth > 0) & (x >= 0) & (y >= 0) & (x < camera.width) & (y < camera.height)
    if not inside.any():
        return None
    reached = np.zeros((camera.height, camera.width), np.uint8)
    reached[y[inside], x[inside]] = 1
    footprint = int(np.ceil(float(camera.K[0, 0]) * voxel / max(float(np.median(depth[inside])), 1e-6)))
    size = 2 * footprint + 1
    return cv2.dilate(reached, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))) > 0


def consistent_masks(masks, rig, points, voxel=CARVE_VOXEL, hull=None):
    """The views' masks (C×H×W float, None where not fresh) kept only where the other views agree:
    a pixel stays where its ray meets the target's visual hull (:func:`target_hull`, or ``hull``
    when given). The band of :func:`body_band` cuts off a neighbour *beside* the target; this cuts
    off one *behind* or in front of it, whom the other views see elsewhere. Masks are returned
    unchanged when there is no hull (fewer than three fresh views, the joints unknown)."""
    kept = target_hull(masks, rig, points, voxel) if hull is None else hull
    if kept is None:
        return masks
    out = list(masks)
    for c, mask in enumerate(masks):
        reached = None if mask is None else hull_reach(rig[c], kept, voxel)
        if reached is not None:
            out[c] = np.where(reached, mask, 0.0).astype(np.float32)
    return out


def filled_mask(camera, hull, source, min_share=FILL_SHARE, voxel=CARVE_VOXEL):
    """A mask (H×W float) for a view that lost the target, from the other views: ``source`` (H×W
    float, or None: the view's own pose-model mask, which may hold the target merged with someone
    else, or a plate subtraction) kept inside the target's hull (N×3 voxels) projected into
    ``camera``, if it covers at least ``min_share`` of that projection; else None."""
    reached = None if source is None else hull_reach(camera, hull, voxel)
    if reached is None:
        return None
    filled = np.where(reached, source, 0.0).astype(np.float32)
    return filled if np.sum(filled > MASK_THRESHOLD) >= min_share * reached.sum() else None


def _bone_distance(voxels, points):
    """Each voxel's (N×3) distance to the nearest of the target's bones (:data:`BONES` and the
    torso's diagonals between its triangulated joints ``points``; infinite without any)."""
    pairs = [*BONES, ("lshoulder", "rhip"), ("rshoulder", "lhip"), ("lshoulder", "rshoulder"), ("lhip", "rhip")]
    a = np.array([points[JOINT_INDEX[p]] for p, _ in pairs])
    b = np.array([points[JOINT_INDEX[q]] for _, q in pairs])
    known = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    if not known.any():
        return np.full(len(voxels), np.inf)
    a, b = a[known], b[known]
    along = b - a
    u = np.clip(np.einsum("nsk,sk->ns", voxels[:, None] - a, along) / np.maximum((along ** 2).sum(axis=1), 1e-12),
                0.0, 1.0)
    return np.linalg.norm(voxels[:, None] - (a + u[..., None] * along), axis=-1).min(axis=1)


def _blanked(image, mask):
    """``image`` with the person of ``mask`` painted over (grey, grown by a few pixels), so that
    the pose model finds the next person."""
    grown = cv2.dilate((mask > 0.2).astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
    out = image.copy()
    out[grown] = 127
    return out


def look_at_point(rig):
    """The point nearest every camera's optical axis (least squares): where a capture's subject stands."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for camera in rig:
        centre = -camera.R.T @ camera.t
        axis = camera.R[2] / np.linalg.norm(camera.R[2])
        projector = np.eye(3) - np.outer(axis, axis)
        A += projector
        b += projector @ centre
    return np.linalg.lstsq(A, b, rcond=None)[0]


class TargetPerson:
    """Keeps every view of ``rig`` (cameras at the footage's size) on one person (see the module).

    ``near``: a world point (metres) the target stands nearest in the first frame; by default the
    point the cameras look at (:func:`look_at_point`). ``background(c, image)``: an optional plate
    subtraction of view ``c`` (H×W float mask), to fill a view that lost the target when its own
    pose-model mask cannot be used (:func:`filled_mask`)."""

    def __init__(self, rig, detector=None, near=None, people=3, background=None):
        self.rig = rig
        self.background = background
        self.detector = MediaPipePerson() if detector is None else detector
        self.near = look_at_point(rig) if near is None else np.asarray(near, float)
        self.people = people  # persons searched per view when the target must be found anew
        self.max_error = 0.015 * float(np.hypot(rig[0].width, rig[0].height))  # pixels, at the footage's size
        self.previous = None  # the last frame's triangulated joints
        self.masks = [None] * len(rig)  # each view's last mask of the target

    def _triangulated(self, pixels, confidences):
        """The 3D joints the views' candidates agree on (left/right swaps of single views undone)."""
        pixels, confidences, _ = fix_swaps(pixels, confidences, self.rig, max_error=self.max_error)
        return triangulate(pixels, confidences, self.rig, max_error=self.max_error)[0]

    def _matched(self, candidate, points, camera):
        """A view's candidate (pixels, confidences, mask) as the person at 3D ``points`` — with its left
        and right labels exchanged when the pose model swapped them all (people seen from behind) —
        or None when it is someone else."""
        pixels, confidences, mask = candidate
        projected = camera.project(np.nan_to_num(points))
        known = np.isfinite(points).all(axis=1) & (confidences > 0.5)
        if known.sum() < MIN_JOINTS // 2:
            return None
        for order in (np.arange(len(JOINTS)), MIRROR):
            errors = np.linalg.norm(projected - pixels[order], axis=1)[known[order]]
            if float(np.mean(errors <= 2 * self.max_error)) >= AGREEMENT:
                return pixels[order], confidences[order], mask
        return None

    def _candidates(self, image, box=None):
        """Up to ``people`` persons in an image (or box): each found person is painted over before the next search."""
        found = []
        for _ in range(self.people):
            candidate = self.detector(image, box)
            if candidate[2] is None or not np.any(candidate[1] > 0.5):
                break
            found.append(candidate)
            image = _blanked(image, candidate[2])
        return found

    def _acquire(self, images):
        """The target's candidate per view (None where not seen) in a frame without a previous one:
        every view's persons, grouped across views by triangulation, the group nearest :attr:`near`."""
        candidates = [self._candidates(image) for image in images]
        groups = []
        for a in range(len(self.rig)):
            for b in range(a + 1, len(self.rig)):
                for first in candidates[a]:
                    for second in candidates[b]:
                        pixels = np.zeros((len(self.rig), len(JOINTS), 2))
                        confidences = np.zeros((len(self.rig), len(JOINTS)))
                        pixels[[a, b]] = first[0], second[0]
                        confidences[[a, b]] = first[1], second[1]
                        points = triangulate(pixels, confidences, self.rig, max_error=self.max_error)[0]
                        if np.sum(np.isfinite(points).all(axis=1)) < MIN_JOINTS:
                            continue
                        chosen = [next((m for m in (self._matched(k, points, camera) for k in view)
                                        if m is not None), None) for view, camera in zip(candidates, self.rig)]
                        seen = sum(k is not None for k in chosen)
                        centre = np.nanmean(points, axis=0)
                        groups.append((seen, -float(np.linalg.norm(centre[:2] - self.near[:2])), chosen))
        if not groups:
            return [None] * len(self.rig), sum(len(v) for v in candidates)
        best = max(g[1] for g in groups if g[0] >= max(2, max(g[0] for g in groups) - 1))
        chosen = next(g[2] for g in groups if g[1] == best)
        return chosen, sum(len(v) + 1 for v in candidates)

    def _search(self, image, box, points, camera):
        """The candidate in ``box`` that fits ``points``, painting over the persons that do not."""
        for _ in range(self.people):
            candidate = self.detector(image, box)
            if candidate[2] is None:
                return None
            matched = self._matched(candidate, points, camera)
            if matched is not None:
                return matched
            image = _blanked(image, candidate[2])
        return None

    def _agreeing(self, chosen, points):
        """The candidates with their labels matched to ``points``, and which views agree."""
        matched = [None if k[2] is None else self._matched(k, points, camera) for k, camera in zip(chosen, self.rig)]
        return ([k if m is None else m for k, m in zip(chosen, matched)],
                np.array([m is not None for m in matched]))

    def frame(self, images):
        """The target's :class:`PersonFrame` in this frame's C RGB images (the footage's size)."""
        if len(images) != len(self.rig):
            raise InputError(f"{len(images)} images for {len(self.rig)} cameras", source="person masks")
        if self.previous is None:
            chosen, searches = self._acquire(images)
        else:
            chosen, searches = [], 0
            for image, camera in zip(images, self.rig):
                box = search_box(self.previous, camera)
                chosen.append(None if box is None else self._search(image, box, self.previous, camera))
                searches += 1
        empty = (np.zeros((len(JOINTS), 2)), np.zeros(len(JOINTS)), None)
        chosen = [empty if k is None else k for k in chosen]
        points = self._triangulated(np.stack([k[0] for k in chosen]), np.stack([k[1] for k in chosen]))
        chosen, agreed = self._agreeing(chosen, points)
        if not agreed.all() and np.sum(np.isfinite(points).all(axis=1)) >= MIN_JOINTS:
            for c in np.flatnonzero(~agreed):  # the views that lost the target: search inside its projected box
                box = search_box(points, self.rig[c])
                again = None if box is None else self._search(images[c], box, points, self.rig[c])
                searches += 1
                if again is not None:
                    chosen[c] = again
            points = self._triangulated(np.stack([k[0] for k in chosen]), np.stack([k[1] for k in chosen]))
            chosen, agreed = self._agreeing(chosen, points)
        pixels = np.stack([k[0] for k in chosen])
        confidences = np.where(agreed[:, None], np.stack([k[1] for k in chosen]), 0.0)
        points = triangulate(pixels, confidences, self.rig, max_error=self.max_error)[0]
        if np.sum(np.isfinite(points).all(axis=1)) >= MIN_JOINTS:
            self.previous = points
        else:
            self.previous = None  # lost: the next frame searches the whole images again
        fresh = [None] * len(self.rig)
        for c, (k, camera) in enumerate(zip(chosen, self.rig)):
            if agreed[c] and k[2] is not None:
                band = body_band(k[0], k[1], points, camera)
                fresh[c] = k[2] if band is None else np.where(band, k[2], 0.0)
        hull = target_hull(fresh, self.rig, points)
        for c, mask in enumerate(fresh if hull is None else consistent_masks(fresh, self.rig, points, hull=hull)):
            if mask is not None:
                self.masks[c] = mask
        filled = np.zeros(len(self.rig), bool)
        for c in ([] if hull is None else [c for c, mask in enumerate(fresh) if mask is None]):
            mask = filled_mask(self.rig[c], hull, chosen[c][2])
            if mask is None and self.background is not None:
                mask = filled_mask(self.rig[c], hull, self.background(c, images[c]))
            if mask is not None:
                self.masks[c], filled[c] = mask, True
        return PersonFrame(pixels, confidences, list(self.masks), points, agreed, searches, filled)


class PlateSubtraction:
    """``(c, image) → H×W float mask``: the running Gaussian (thesis §3.6.1) of camera ``c``'s footage
    against its plate, for :class:`TargetPerson` to fill a view that lost the target. Each camera's
    plate is estimated from the whole clip (:func:`addon.tracking.footage.estimate_plate`: people
    move more over a longer span) when first needed, unless given (camera name → RGB at the footage's size); subtraction runs at
    ``work_width`` at most."""

    def __init__(self, footage, names, plates=None, work_width=544):
        self.footage, self.names = footage, list(names)
        self.plates, self.work_width, self.models = dict(plates or {}), work_width, {}

    def __call__(self, c, image):
        from .footage import _resized, estimate_plate

        name = self.names[c]
        height, width = image.shape[:2]
        work = (width, height) if width <= self.work_width else \
            (self.work_width, max(1, round(height * self.work_width / width)))
        if name not in self.models:
            plate = self.plates.get(name)
            plate = estimate_plate(self.footage[name], size=work) if plate is None \
                else _resized(plate, work)
            self.models[name] = RunningGaussianBackground(plate)
        mask = _holes_filled(clean(self.models[name].apply(_resized(image, work)))).astype(np.float32)
        return cv2.resize(mask, (width, height), interpolation=cv2.INTER_LINEAR)


def _holes_filled(mask):
    """``mask`` (H×W bool) with the background it encloses filled: skin against a wall of its colour
    leaves holes in a subtracted torso (a loop of an arm against the body is filled too)."""
    outside = np.pad(~mask, 1, constant_values=True).astype(np.uint8)
    cv2.floodFill(outside, None, (0, 0), 2)
    return (outside[1:-1, 1:-1] != 2)


def person_silhouettes(footage, rig, start=0, count=None, cleanup=True, detector=None, progress=None,
                       should_stop=None, plates=None):
    """Silhouettes T×C×H×W (bool, at each camera's size in ``rig``) of the target person, from
    learned masks (:class:`TargetPerson`) of the footage (camera name → :class:`Footage`).

    Returns ``(silhouettes, foreground ratios T×C, keypoints)``; ``keypoints`` holds ``pixels``
    (T×C×J×2) and ``confidences`` (T×C×J) at the footage's size, ``image_sizes``, ``agreed``
    (T×C; where false the view lost the target) and ``filled`` (T×C; where true a lost view's mask
    was filled from the other views, :func:`filled_mask`, against ``plates`` or estimated ones; where
    both are false the view kept its last mask) for a keypoint file and the summary."""
    full = type(rig)([camera.scaled(*footage[camera.name].size) for camera in rig])
    total = count if count is not None else min(footage[c.name].frame_count for c in rig) - start
    target = TargetPerson(full, detector, background=PlateSubtraction(footage, rig.names, plates=plates))
    streams = [footage[camera.name].frames(start, total) for camera in rig]
    silhouettes, pixels, confidences, agreed, filled = [[] for _ in rig], [], [], [], []
    for index in range(total):
        images = [next(stream) for stream in streams]
        result = target.frame(images)
        views = []
        for camera, mask in zip(rig, result.masks):
            if mask is None:
                views.append(np.zeros((camera.height, camera.width), bool))
                continue
            small = cv2.resize(mask, (camera.width, camera.height), interpolation=cv2.INTER_AREA) > MASK_THRESHOLD
            views.append(clean(small) if cleanup else small)
        for view, mask in zip(silhouettes, views):
            view.append(mask)
        pixels.append(result.pixels)
        confidences.append(result.confidences)
        agreed.append(result.agreed)
        filled.append(result.filled)
        if should_stop is not None and should_stop():
            raise InterruptedError(f"stopped while finding the person at frame {start + index}")
        if progress is not None and (index + 1 == total or (index + 1) % 10 == 0):
            progress("all cameras", index + 1, total)
    ratios = np.stack([np.stack(view).reshape(total, -1).mean(axis=1) for view in silhouettes], axis=1)
    silhouettes = stack_views([np.stack(view) for view in silhouettes], rig.names)
    keypoints = {"pixels": np.stack(pixels), "confidences": np.stack(confidences),
                 "image_sizes": np.array([footage[c.name].size for c in rig]), "cameras": list(rig.names),
                 "agreed": np.stack(agreed), "filled": np.stack(filled), "detector": DETECTOR}
    return silhouettes, ratios, keypoints
