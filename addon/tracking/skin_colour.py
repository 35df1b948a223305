"""Image-based part detectors: per-view maps of how likely each pixel shows an extremity (thesis §3.5.3).

A *part detector* is any object with ``parts`` (the effector names it fires on) and
``probability_maps(images) → [H×W float32 in 0..1]`` for the RGB images (H×W×3 uint8) of one
frame, one map per view.  :class:`SkinColourModel` is the default: the skin detector of Jones and
Rehg [JR99] — a Bayes classifier on RGB colour histograms of skin and non-skin pixels,
``P(skin | c) = P(c | skin)·π / (P(c | skin)·π + P(c | ¬skin)·(1 − π))``.  The prior π is 0.5 by
default — Jones and Rehg's likelihood-ratio test at θ = 1: skin is rare in full-body frames
(about 1 % of the pixels), so the training frequency would put no pixel above 0.5.  It fires on
head and hands alike; the multi-view fusion and the assignment tell them apart.

Training data: labelled pixels from synthetic renders (:func:`train_from_synth`: the composite
footage, labelled by the flat skin colour of the ``rgb`` images) and frames the user marks
(:func:`train_from_marked`: a mask per image, 255 = skin, 0 = not skin, anything else unlabelled).
Models are saved as a plain ``.npz`` (counts and settings, no pickles) and validated on load.
"""

from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter

from ..body.errors import InputError
from ..body.fileio import atomic_path
from .observations import IMAGE_SUFFIXES

MODEL_SCHEMA = "articula.skin-colour/1"
SKIN_PARTS = ("head", "lhand", "rhand")
BINS = 32  # per channel, as Jones & Rehg's best-performing histogram size


class SkinColourModel:
    """Skin and non-skin RGB histograms (``bins``³ counts) and the posterior map they give.

    ``smoothing`` is the σ (bins) of a Gaussian blur of both histograms before lookup: colours
    near the training colours get their class, unseen colours far from both get 0.  ``prior`` is
    π (None: the share of skin among the training pixels).
    """

    parts = SKIN_PARTS

    def __init__(self, bins=BINS, smoothing=1.0, skin=None, nonskin=None, prior=0.5):
        if not (isinstance(bins, (int, np.integer)) and 2 <= bins <= 256 and 256 % bins == 0):
            raise InputError(f"bins must divide 256 (2..256), got {bins}", source="skin colour model")
        if prior is not None and not 0 < prior < 1:
            raise InputError(f"the skin prior must be in (0, 1), got {prior}", source="skin colour model")
        self.bins, self.smoothing, self.prior = int(bins), float(smoothing), prior
        shape = (self.bins,) * 3
        self.skin = np.zeros(shape) if skin is None else np.asarray(skin, dtype=float)
        self.nonskin = np.zeros(shape) if nonskin is None else np.asarray(nonskin, dtype=float)
        if self.skin.shape != shape or self.nonskin.shape != shape:
            raise InputError(f"histograms must be {shape}", source="skin colour model")
        self._posterior = None

    @property
    def trained(self):
        return self.skin.sum() > 0 and self.nonskin.sum() > 0

    def _index(self, image):
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise InputError(f"expected an H×W×3 8-bit RGB image, got {image.dtype} {image.shape}",
                             source="skin colour model")
        q = (image // (256 // self.bins)).astype(np.intp)
        return (q[..., 0] * self.bins + q[..., 1]) * self.bins + q[..., 2]

    def add(self, image, skin_mask, labelled=None):
        """Count the pixels of an RGB image: ``skin_mask`` True = skin; only ``labelled`` pixels
        (all when None) count, the others as non-skin."""
        index = self._index(image)
        skin_mask = np.asarray(skin_mask, dtype=bool)
        labelled = np.ones_like(skin_mask) if labelled is None else np.asarray(labelled, dtype=bool)
        if skin_mask.shape != index.shape or labelled.shape != index.shape:
            raise InputError(f"mask of shape {skin_mask.shape} for an image of {index.shape}",
                             source="skin colour model")
        size = self.bins ** 3
        self.skin += np.bincount(index[skin_mask & labelled], minlength=size).reshape(self.skin.shape)
        self.nonskin += np.bincount(index[~skin_mask & labelled], minlength=size).reshape(self.skin.shape)
        self._posterior = None
        return self

    def posterior(self):
        """P(skin | colour bin) (bins³), from the smoothed, normalised histograms."""
        if self._posterior is None:
            if not self.trained:
                raise InputError("the skin colour model has no skin or no non-skin examples yet",
                                 source="skin colour model")
            s, n = self.skin, self.nonskin
            if self.smoothing > 0:
                s, n = (gaussian_filter(h, self.smoothing, mode="constant") for h in (s, n))
            prior = self.skin.sum() / (self.skin.sum() + self.nonskin.sum()) if self.prior is None else self.prior
            likely_skin = s / s.sum() * prior
            likely_not = n / n.sum() * (1 - prior)
            total = likely_skin + likely_not
            self._posterior = np.where(total > 0, likely_skin / np.maximum(total, 1e-300), 0.0).astype(np.float32)
        return self._posterior

    def probability(self, image):
        """P(skin) per pixel (H×W float32) of an RGB image."""
        return self.posterior().ravel()[self._index(image)]

    def probability_maps(self, images):
        """One probability map per view of a frame (the part-detector interface)."""
        return [self.probability(image) for image in images]

    def save(self, path):
        """Write the model as ``.npz`` (atomically)."""
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, schema=np.array(MODEL_SCHEMA), bins=np.array(self.bins),
                                smoothing=np.array(self.smoothing), skin=self.skin, nonskin=self.nonskin,
                                prior=np.array(np.nan if self.prior is None else self.prior))
        return Path(path)

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save`; InputError naming the file when it is not one."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["schema"]) != MODEL_SCHEMA:
                    raise InputError(f"not a skin colour model (schema {str(data['schema'])!r})", source=path)
                prior = float(data["prior"])
                model = cls(int(data["bins"]), float(data["smoothing"]), data["skin"], data["nonskin"],
                            None if np.isnan(prior) else prior)
        except FileNotFoundError:
            raise InputError("file not found", source=path) from None
        except KeyError as exc:
            raise InputError(f"missing array {exc.args[0]!r}: not a skin colour model", source=path) from None
        except (OSError, ValueError) as exc:
            raise InputError(f"not a skin colour model ({exc})", source=path) from None
        if not (np.all(np.isfinite(model.skin)) and np.all(model.skin >= 0) and np.all(np.isfinite(model.nonskin))
                and np.all(model.nonskin >= 0)):
            raise InputError("histogram counts must be finite and non-negative", source=path)
        return model


def _read_rgb(path):
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError("unreadable image", source=path)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def train_from_synth(folder, model=None, every=5, footage="composite"):
    """Add the pixels of a synth folder's footage (every ``every``-th frame of every camera),
    labelled skin where its flat ``rgb`` render shows the skin colour (addon.tracking.synth)."""
    import json

    from .synth import SKIN_BGR

    folder = Path(folder)
    try:
        info = json.loads((folder / "ground_truth.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"not a synth folder ({exc})", source=folder) from None
    model = model or SkinColourModel()
    skin_rgb = np.array(SKIN_BGR[::-1], dtype=np.uint8)
    for camera in info["cameras"]:
        labels = sorted((folder / camera / "rgb").glob("*.png"))[::max(1, int(every))]
        if not labels:
            raise InputError("no rgb renders", source=folder / camera / "rgb")
        for label_path in labels:
            image = _read_rgb(folder / camera / footage / label_path.name)
            model.add(image, np.all(_read_rgb(label_path) == skin_rgb, axis=2))
    return model


def train_from_marked(images, masks, model=None):
    """Add user-marked frames: RGB images (arrays or paths) and masks (arrays or paths, 255 = skin,
    0 = not skin, other values unlabelled)."""
    if len(images) != len(masks) or not len(images):
        raise InputError(f"{len(images)} images and {len(masks)} masks: give one mask per image",
                         source="marked frames")
    model = model or SkinColourModel()
    for image, mask in zip(images, masks):
        source = mask if isinstance(mask, (str, Path)) else "marked frames"
        image = _read_rgb(image) if isinstance(image, (str, Path)) else np.asarray(image)
        if isinstance(mask, (str, Path)):
            mask = cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE)
            if mask is None:
                raise InputError("unreadable mask", source=source)
        mask = np.asarray(mask)
        if mask.shape != image.shape[:2]:
            raise InputError(f"mask is {mask.shape[1]}×{mask.shape[0]}, its image {image.shape[1]}×{image.shape[0]}",
                             source=source)
        model.add(image, mask == 255, (mask == 255) | (mask == 0))
    return model


def marked_frames(images_dir, masks_dir):
    """The images of ``images_dir`` and, for each, the mask of the same name in ``masks_dir``
    (for :func:`train_from_marked`); an error names the frames without a mask."""
    images_dir, masks_dir = Path(images_dir), Path(masks_dir)
    if not images_dir.is_dir():
        raise InputError("folder not found", source=images_dir)
    images = sorted(p for p in images_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    masks = [next(iter(sorted(masks_dir.glob(image.stem + ".*"))), None) for image in images]
    unmarked = [image.name for image, mask in zip(images, masks) if mask is None]
    if unmarked:
        raise InputError(f"no mask for {', '.join(unmarked)}", source=masks_dir)
    return images, masks


def train_skin_model(out_path, synth_dirs=(), images_dir=None, masks_dir=None, every=5, base=None, progress=None):
    """Train the part detector's skin colour model as Train Skin Colour and ``train-skin`` do: the pixels
    of synthetic takes (:func:`train_from_synth`) and/or marked frames — each image of ``images_dir``
    with the mask of the same name in ``masks_dir`` (:func:`train_from_marked`) — added to ``base``
    (a .npz) or to an empty model; written atomically to ``out_path``.  ``progress(message)`` after
    each source.  Returns (model, path)."""
    if not synth_dirs and not images_dir:
        raise InputError("give a synthetic take folder and/or a folder of marked frames with their masks",
                         source="skin colour training")
    report = progress or (lambda message: None)
    model = SkinColourModel.load(base) if base else SkinColourModel()
    for folder in synth_dirs:
        train_from_synth(folder, model, every=every)
        report(f"learnt the pixels of {folder}")
    if images_dir:
        if not masks_dir:
            raise InputError("marked frames need a folder of masks", source=images_dir)
        images, masks = marked_frames(images_dir, masks_dir)
        train_from_marked(images, masks, model)
        report(f"learnt {len(images)} marked frames of {images_dir}")
    return model, model.save(out_path)
