#!/usr/bin/env python
"""Build the Articula Blender extension (.zip).

Steps:

1. stage ``addon/`` contents + ``blender_manifest.toml`` into a temporary directory (the
   extension CLI requires ``__init__.py`` beside the manifest);
2. unless ``--no-wheels``: ``pip download`` binary wheels of the bundled dependencies
   (scipy, scikit-learn, opencv-python-headless, dtaidistance, tomotopy, ruptures, moderngl
   and their pure-Python dependencies; never
   numpy, which Blender ships) for each ``--platform`` into the staged ``./wheels`` and
   write ``wheels = [...]`` / ``platforms = [...]`` into the *staged* manifest;
3. validate and build with the extension CLI shipped inside the bpy wheel
   (``bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py``), run with
   ``sys.executable``; the tags are checked against Blender's own tag list;
4. validate the produced archive(s).

Usage::

    python scripts/build_extension.py --no-wheels                 # pure-Python build, all platforms
    python scripts/build_extension.py --platform linux-x64        # bundle Linux wheels
    python scripts/build_extension.py --split-platforms           # all 4 platforms, one zip each

Exit status 0 on success; 1 on a build/validation error, 2 on a usage error.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
import zipfile
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
ADDON_DIR = REPO_ROOT / "addon"
MANIFEST_NAME = "blender_manifest.toml"
MANIFEST_PATH = REPO_ROOT / MANIFEST_NAME
LOCK_PATH = REPO_ROOT / "requirements.lock"  # the tested versions, bundled as they are

PYTHON_VERSION = "3.11"  # Blender 4.2 .. 5.0 embed CPython 3.11.

# Blender platform -> pip ``--platform`` tags (pip tries them all; macOS tags also match
# older macOS versions).  macOS 13: the oldest release opencv-python-headless 4.11 has
# wheels for (scipy/scikit-learn arm64 need 12, x86_64 10.x), so the macOS bundle needs
# macOS 13+ although Blender itself runs on 11.2+.
PLATFORM_TAGS: dict[str, tuple[str, ...]] = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_13_0_arm64",),
    "macos-x64": ("macosx_13_0_x86_64",),
}

# Bundled distributions.  Pure-Python dependencies are listed explicitly because wheels are
# downloaded with --no-deps (so pip never drags numpy in); the build checks that every
# runtime requirement of a bundled wheel is bundled too (or is numpy).
BINARY_PACKAGES = ("scipy", "scikit-learn", "opencv-python-headless", "dtaidistance", "tomotopy", "ruptures",
                   "moderngl", "glcontext", "matplotlib", "contourpy", "kiwisolver", "pillow", "fonttools")
# matplotlib (report figures) needs cycler, pyparsing, python-dateutil (→ tzdata), packaging besides the above
PURE_PACKAGES = ("joblib", "threadpoolctl", "narwhals", "cloudpickle", "tomli-w", "cycler", "pyparsing",
                 "python-dateutil", "tzdata", "packaging")
NEVER_BUNDLE = frozenset({"numpy"})  # Blender ships numpy; bundling a second copy breaks bpy.
# numpy of Blender 4.2 .. 5.0 (the bpy 5.0 wheel requires numpy>=1.26,<2): every bundled
# wheel's numpy requirement must accept it.
BLENDER_NUMPY = "1.26.4"

ADDON_IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.pyo", ".*", "*.zip", "wheels")


class BuildError(Exception):
    """A build step failed; the message says which and why."""


# --------------------------------------------------------------------------------------
# Extension CLI
# --------------------------------------------------------------------------------------

_CLI_REL = Path("addons_core", "bl_pkg", "cli", "blender_ext.py")
_TAGS_REL = Path("modules", "_bpy_internal", "extensions", "tags.py")


def _bpy_location() -> Path | None:
    """A path inside the installed bpy wheel, without importing bpy when possible."""
    module = sys.modules.get("bpy")
    if module is not None and getattr(module, "__file__", None):
        # Once imported, bpy.__file__ is ``bpy/<ver>/scripts/modules/bpy/__init__.py``.
        return Path(module.__file__).resolve()
    try:
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin:
        return None
    return Path(spec.origin).resolve()  # ``site-packages/bpy/__init__.so``


def find_scripts_dir() -> Path:
    """Blender's ``<ver>/scripts`` directory holding ``addons_core/bl_pkg/cli/blender_ext.py``."""
    override = os.environ.get("ARTICULA_BLENDER_EXT_CLI")
    if override:
        cli = Path(override).resolve()
        if not cli.is_file():
            raise BuildError(f"ARTICULA_BLENDER_EXT_CLI={override!r} is not a file")
        return cli.parents[3]
    location = _bpy_location()
    if location is None:
        raise BuildError(
            "cannot find the bpy module: the extension CLI (blender_ext.py) is taken from the "
            "bpy wheel. Install it (pip install bpy==5.0.1) or set ARTICULA_BLENDER_EXT_CLI to "
            "the path of <blender>/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py"
        )
    for parent in location.parents:
        if (parent / _CLI_REL).is_file():
            return parent
        candidates = sorted(parent.glob(f"*/scripts/{_CLI_REL.as_posix()}"))
        if candidates:
            return candidates[-1].parents[3]
    raise BuildError(f"bpy found at {location} but it contains no scripts/{_CLI_REL.as_posix()}")


def find_extension_cli() -> Path:
    override = os.environ.get("ARTICULA_BLENDER_EXT_CLI")
    if override:
        return Path(override).resolve()
    return find_scripts_dir() / _CLI_REL


def find_valid_tags() -> Path | None:
    """Blender's list of valid tags (what ``blender --command extension build`` checks)."""
    try:
        tags = find_scripts_dir() / _TAGS_REL
    except BuildError:
        return None
    return tags if tags.is_file() else None


def run_cli(*args: str, check: bool = False) -> subprocess.CompletedProcess:
    """Run ``blender_ext.py <args>`` with this interpreter; output is captured."""
    cmd = [sys.executable, str(find_extension_cli()), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise BuildError(
            f"extension CLI failed (exit {proc.returncode}): {' '.join(args)}\n"
            f"{proc.stdout}{proc.stderr}".rstrip()
        )
    return proc


def _tags_args() -> list[str]:
    tags = find_valid_tags()
    return ["--valid-tags", str(tags)] if tags else []


def validate(path: Path) -> subprocess.CompletedProcess:
    """``blender_ext.py validate <path>`` (a staged directory or a built .zip); raises on error."""
    return run_cli("validate", *_tags_args(), str(path), check=True)


# --------------------------------------------------------------------------------------
# Staging
# --------------------------------------------------------------------------------------

def load_manifest(path: Path = MANIFEST_PATH) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise BuildError(f"manifest not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise BuildError(f"manifest {path} is not valid TOML: {exc}") from None


def stage(dest: Path, addon_dir: Path = ADDON_DIR, manifest: Path = MANIFEST_PATH) -> Path:
    """Copy the add-on package contents and the manifest into ``dest`` (created)."""
    if not (addon_dir / "__init__.py").is_file():
        raise BuildError(f"{addon_dir} has no __init__.py: not an add-on package")
    if not manifest.is_file():
        raise BuildError(f"manifest not found: {manifest}")
    shutil.copytree(addon_dir, dest, ignore=ADDON_IGNORE, dirs_exist_ok=True)
    shutil.copy2(manifest, dest / MANIFEST_NAME)
    return dest


def write_manifest_wheels(manifest_path: Path, wheels: list[str], platforms: list[str]) -> None:
    """Set ``wheels`` and ``platforms`` in a (staged) manifest."""
    try:
        import tomli_w
    except ImportError:
        raise BuildError("tomli-w is needed to write the staged manifest: pip install tomli-w") from None
    data = load_manifest(manifest_path)
    data["wheels"] = wheels
    data["platforms"] = platforms
    with open(manifest_path, "wb") as fh:
        tomli_w.dump(data, fh)


# --------------------------------------------------------------------------------------
# Wheels
# --------------------------------------------------------------------------------------

def _norm(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def locked_versions(lock: Path = LOCK_PATH) -> dict[str, str]:
    """``{normalised name: version}`` of the ``name==version`` lines of requirements.lock."""
    try:
        lines = lock.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise BuildError(f"{lock}: cannot read the lock file ({exc.strerror}); "
                         "scripts/refresh_lock.sh writes it") from None
    versions = {}
    for line in lines:
        head = line.split(";")[0].split("\\")[0].strip()
        if "==" in head and not head.startswith("#"):
            name, version = head.split("==", 1)
            versions[_norm(name)] = version.strip()
    return versions


def default_requirements(pin_locked: bool = True, lock: Path = LOCK_PATH) -> list[str]:
    """Requirement strings, pinned to requirements.lock (the tested set) unless ``pin_locked`` is off."""
    if not pin_locked:
        return [*BINARY_PACKAGES, *PURE_PACKAGES]
    versions = locked_versions(lock)
    missing = [name for name in (*BINARY_PACKAGES, *PURE_PACKAGES) if _norm(name) not in versions]
    if missing:
        raise BuildError(f"{lock}: no pinned version of {', '.join(missing)}; re-run scripts/refresh_lock.sh")
    return [f"{name}=={versions[_norm(name)]}" for name in (*BINARY_PACKAGES, *PURE_PACKAGES)]


def pip_download(requirements: list[str], platform: str, dest: Path) -> list[Path]:
    """Download one wheel per requirement into ``dest``; returns the files pip chose."""
    if platform not in PLATFORM_TAGS:
        raise BuildError(f"unknown platform {platform!r}; choose from {', '.join(PLATFORM_TAGS)}")
    cmd = [
        sys.executable, "-m", "pip", "download",
        "--only-binary=:all:", "--no-deps", "--disable-pip-version-check",
        "--python-version", PYTHON_VERSION, "--implementation", "cp",
        "--dest", str(dest),
    ]
    for tag in PLATFORM_TAGS[platform]:
        cmd += ["--platform", tag]
    cmd += requirements
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(
            f"pip download failed for {platform} ({' '.join(requirements)}):\n"
            f"{proc.stderr.strip() or proc.stdout.strip()}"
        )
    # pip reports each chosen file as "Saved <path>" or "File was already downloaded <path>";
    # parsing that (rather than globbing dest) ignores other versions left in the cache.
    chosen = []
    for line in proc.stdout.splitlines():
        line = line.strip()
        for prefix in ("Saved ", "File was already downloaded "):
            if line.startswith(prefix) and line.endswith(".whl"):
                chosen.append(dest / Path(line[len(prefix):]).name)
    return list(dict.fromkeys(chosen))


def _wheel_dist_name(path: Path) -> str:
    return _norm(path.name.split("-")[0])


# PEP 508 marker environment of each Blender platform (for evaluating Requires-Dist).
MARKER_ENV: dict[str, dict[str, str]] = {
    "linux-x64": {"sys_platform": "linux", "platform_system": "Linux", "platform_machine": "x86_64",
                  "os_name": "posix"},
    "windows-x64": {"sys_platform": "win32", "platform_system": "Windows",
                    "platform_machine": "AMD64", "os_name": "nt"},
    "macos-arm64": {"sys_platform": "darwin", "platform_system": "Darwin",
                    "platform_machine": "arm64", "os_name": "posix"},
    "macos-x64": {"sys_platform": "darwin", "platform_system": "Darwin",
                  "platform_machine": "x86_64", "os_name": "posix"},
}


def _wheel_requirements(path: Path, platform: str = "linux-x64") -> list:
    """Requirements (``packaging`` objects) a wheel has at run time on ``platform``.

    Entries behind an ``extra`` or a marker false for Blender's Python 3.11 on that
    platform are left out.
    """
    from pip._vendor.packaging.requirements import InvalidRequirement, Requirement

    env = {"python_version": PYTHON_VERSION, "python_full_version": PYTHON_VERSION + ".9",
           "implementation_name": "cpython", "platform_python_implementation": "CPython",
           "extra": "", **MARKER_ENV[platform]}
    with zipfile.ZipFile(path) as zf:
        meta = next((n for n in zf.namelist() if n.endswith(".dist-info/METADATA")), None)
        lines = zf.read(meta).decode("utf-8", "replace").splitlines() if meta else []
    reqs = []
    for line in lines:
        if not line.startswith("Requires-Dist:"):
            continue
        try:
            req = Requirement(line.split(":", 1)[1].strip())
        except InvalidRequirement:
            raise BuildError(f"{path.name}: unparsable requirement {line!r}") from None
        if req.marker is None or req.marker.evaluate(env):
            reqs.append(req)
    return reqs


def check_bundle(wheels: list[Path], platform: str, numpy_version: str = BLENDER_NUMPY) -> None:
    """Every run-time requirement of the bundled wheels is bundled, or is Blender's numpy."""
    bundled = {_wheel_dist_name(w) for w in wheels}
    for wheel in wheels:
        for req in _wheel_requirements(wheel, platform):
            name = _norm(req.name)
            if name in NEVER_BUNDLE:
                if not req.specifier.contains(numpy_version, prereleases=True):
                    raise BuildError(
                        f"{wheel.name} needs {req} but Blender ships numpy {numpy_version}: "
                        "pin an older version (drop --no-pin)"
                    )
            elif name not in bundled:
                raise BuildError(
                    f"{wheel.name} requires {req.name} on {platform}, which is not bundled: "
                    "add it to PURE_PACKAGES in scripts/build_extension.py"
                )


def collect_wheels(platforms: list[str], wheels_dir: Path, cache_dir: Path,
                   requirements: list[str]) -> list[Path]:
    """Download (cached) wheels for every platform and copy them into ``wheels_dir``."""
    wheels_dir.mkdir(parents=True, exist_ok=True)
    collected: dict[str, Path] = {}
    for platform in platforms:
        pdir = cache_dir / platform
        pdir.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        found = [w for w in pip_download(requirements, platform, pdir) if w.is_file()]
        wanted = {_norm(r.split("=")[0]) for r in requirements}
        missing = wanted - {_wheel_dist_name(w) for w in found}
        if missing:
            raise BuildError(f"no wheel downloaded for {platform}: {', '.join(sorted(missing))}")
        found = [w for w in found if _wheel_dist_name(w) not in NEVER_BUNDLE]
        check_bundle(found, platform)
        for wheel in found:
            collected.setdefault(wheel.name, wheel)
        print(f"  wheels for {platform}: {len(found)} in {time.perf_counter() - started:.1f}s")

    out = []
    for name, wheel in sorted(collected.items()):
        target = wheels_dir / name
        shutil.copy2(wheel, target)
        out.append(target)
    return out


# --------------------------------------------------------------------------------------
# Build
# --------------------------------------------------------------------------------------

def build(output_dir: Path, platforms: list[str] | None = None, wheels: bool = True,
          split_platforms: bool = False, cache_dir: Path | None = None,
          pin_locked: bool = True, keep_staging: Path | None = None) -> list[Path]:
    """Build the extension archive(s) into ``output_dir``; returns their paths."""
    platforms = list(dict.fromkeys(platforms or []))
    for platform in platforms:
        if platform not in PLATFORM_TAGS:
            raise BuildError(f"unknown platform {platform!r}; choose from {', '.join(PLATFORM_TAGS)}")
    if wheels and not platforms:
        platforms = list(PLATFORM_TAGS)
    if split_platforms and not (wheels and platforms):
        raise BuildError("--split-platforms needs wheels (drop --no-wheels)")

    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    manifest = load_manifest()
    with tempfile.TemporaryDirectory(prefix="articula-build-") as tmp:
        staging = Path(keep_staging) if keep_staging else Path(tmp) / "articula"
        if staging.exists() and any(staging.iterdir()):
            raise BuildError(f"staging directory {staging} exists and is not empty")
        stage(staging)
        if wheels:
            cache = Path(cache_dir) if cache_dir else _default_cache_dir()
            print(f"downloading wheels for {', '.join(platforms)} (cache {cache})")
            files = collect_wheels(platforms, staging / "wheels", cache,
                                   default_requirements(pin_locked))
            write_manifest_wheels(staging / MANIFEST_NAME,
                                  [f"./wheels/{w.name}" for w in files], platforms)
        validate(staging)

        args = ["build", "--source-dir", str(staging), "--output-dir", str(output_dir), *_tags_args()]
        if split_platforms:
            args.append("--split-platforms")
        run_cli(*args, check=True)

    stem = f"{manifest['id']}-{manifest['version']}"
    if split_platforms:
        built = [output_dir / f"{stem}-{p.replace('-', '_')}.zip" for p in platforms]
    else:
        built = [output_dir / f"{stem}.zip"]
    for path in built:
        if not path.is_file():
            raise BuildError(f"the extension CLI reported success but {path} is missing")
        validate(path)
    return built


def _default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "articula" / "wheels"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-wheels", action="store_true",
                        help="do not bundle dependency wheels (offline, platform independent)")
    parser.add_argument("--platform", action="append", choices=sorted(PLATFORM_TAGS), default=[],
                        help="Blender platform to bundle wheels for (repeatable; default: all)")
    parser.add_argument("--output-dir", type=Path, default=REPO_ROOT / "dist",
                        help="where the .zip is written (default: dist/)")
    parser.add_argument("--split-platforms", action="store_true",
                        help="one archive per platform (each with only its wheels)")
    parser.add_argument("--wheel-cache", type=Path, default=None,
                        help="download cache (default: ~/.cache/articula/wheels)")
    parser.add_argument("--no-pin", action="store_true",
                        help="bundle the newest wheels instead of the versions of requirements.lock")
    parser.add_argument("--keep-staging", type=Path, default=None,
                        help="stage into this directory and leave it there (debugging)")
    args = parser.parse_args(argv)
    if args.no_wheels and args.platform:
        parser.error("--platform only applies when wheels are bundled (drop --no-wheels)")

    started = time.perf_counter()
    try:
        built = build(args.output_dir, platforms=args.platform, wheels=not args.no_wheels,
                      split_platforms=args.split_platforms, cache_dir=args.wheel_cache,
                      pin_locked=not args.no_pin, keep_staging=args.keep_staging)
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for path in built:
        print(f"built {path} ({path.stat().st_size / 1e6:.2f} MB)")
    print(f"done in {time.perf_counter() - started:.1f}s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
