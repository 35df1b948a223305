"""Motion-capture file readers (BVH, ASF/AMC) into one source-skeleton motion, Z-up metres."""

from pathlib import Path

from ..errors import InputError
from .asf_amc import AsfSkeleton, read_amc, read_asf, read_asf_amc
from .bvh import read_bvh, write_bvh
from .source import SourceMotion

__all__ = ["AsfSkeleton", "SourceMotion", "find_asf", "read_amc", "read_asf", "read_asf_amc", "read_bvh",
           "read_motion", "write_bvh"]


def read_motion(path, skeleton_path=None, **options):
    """Read a ``.bvh`` file, or an ``.amc`` file with its ``skeleton_path`` ASF, by extension."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return read_bvh(path, **options)
    if suffix == ".amc":
        if skeleton_path is None:
            raise InputError("an AMC motion needs its ASF skeleton file", source=path, where="skeleton_path")
        return read_asf_amc(skeleton_path, path, **options)
    raise InputError(f"unknown motion file type {path.suffix!r} (expected .bvh or .amc)", source=path)


def find_asf(amc_path):
    """The ASF skeleton beside an AMC file: ``<stem>.asf``, the CMU subject's ``<subject>.asf``
    (``13_30.amc`` -> ``13.asf``), or the folder's only ``.asf``; ``None`` when none fits."""
    amc_path = Path(amc_path)
    folder = amc_path.parent
    for stem in (amc_path.stem, amc_path.stem.split("_")[0]):
        for candidate in (folder / f"{stem}.asf", folder / f"{stem}.ASF"):
            if candidate.is_file():
                return candidate
    try:
        found = [p for p in folder.iterdir() if p.suffix.lower() == ".asf" and p.is_file()]
    except OSError:
        return None
    return found[0] if len(found) == 1 else None
