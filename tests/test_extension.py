"""Packaging: the extension builds, validates, installs into Blender and really enables.

Everything here is offline (``--no-wheels``).  Installation runs in a subprocess because
``BLENDER_USER_RESOURCES`` must be set before bpy is imported, and other tests in the same
pytest process have usually imported bpy already.
"""

import importlib.util
import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.bpy

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "scripts" / "build_extension.py"
ADDON_MODULE = "bl_ext.user_default.articula"
PANEL = "ARTICULA_PT_motion_analysis"


def _load_build_module():
    spec = importlib.util.spec_from_file_location("articula_build_extension", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


be = _load_build_module()

# Runs in a fresh interpreter with BLENDER_USER_RESOURCES set; prints one JSON line.
INSTALL_SCRIPT = r"""
import json, os, sys
zip_path = sys.argv[1]
import bpy, addon_utils
try:
    result = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True)
    error = None
except RuntimeError as exc:  # raised when the operator reports an ERROR (e.g. register failed)
    result, error = set(), str(exc)
module = "bl_ext.user_default.articula"
addon = bpy.context.preferences.addons.get(module)
prefs = addon.preferences if addon is not None else None
repo = next((r for r in bpy.context.preferences.extensions.repos if r.module == "user_default"), None)
out = {
    "operator": sorted(result),
    "error": error,
    "addons": list(bpy.context.preferences.addons.keys()),
    "check": list(addon_utils.check(module)),
    "panel": hasattr(bpy.types, "ARTICULA_PT_motion_analysis"),
    "prefs": None if prefs is None else {
        "type": type(prefs).__name__,
        "default_render_backend": prefs.default_render_backend,
        "worker_processes": prefs.worker_processes,
        "output_folder": prefs.output_folder,
        "backends": [i.identifier for i in
                     prefs.bl_rna.properties["default_render_backend"].enum_items],
    },
    "repo_dir": repo.directory if repo is not None else None,
}
if addon is not None:
    ui = sys.modules.get(module + ".ui")
    out["version"] = ui.addon_version() if ui is not None else None
    addon_utils.disable(module, default_set=True)
    out["panel_after_disable"] = hasattr(bpy.types, "ARTICULA_PT_motion_analysis")
    out["enabled_after_disable"] = module in bpy.context.preferences.addons
print("RESULT " + json.dumps(out))
"""


def _install(zip_path: Path, resources: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("BLENDER_USER_")}
    env["BLENDER_USER_RESOURCES"] = str(resources)
    proc = subprocess.run([sys.executable, "-c", INSTALL_SCRIPT, str(zip_path)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, proc.stdout + proc.stderr
    result = json.loads(lines[-1][len("RESULT "):])
    result["log"] = proc.stdout + proc.stderr
    return result


def _manifest_version() -> str:
    with open(REPO / "blender_manifest.toml", "rb") as fh:
        return tomllib.load(fh)["version"]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--no-wheels", "--output-dir", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    zips = sorted(out.glob("*.zip"))
    assert [z.name for z in zips] == [f"articula-{_manifest_version()}.zip"], proc.stdout
    return zips[0]


# --------------------------------------------------------------------------------------
# Manifest
# --------------------------------------------------------------------------------------

def test_manifest_fields():
    with open(REPO / "blender_manifest.toml", "rb") as fh:
        m = tomllib.load(fh)
    with open(REPO / "pyproject.toml", "rb") as fh:
        project = tomllib.load(fh)["project"]
    assert m["schema_version"] == "1.0.0"
    assert m["id"] == "articula" and m["type"] == "add-on" and m["name"] == "Articula"
    assert m["version"] == project["version"], "keep manifest and pyproject versions in sync"
    assert len(m["tagline"]) <= 64 and m["tagline"][-1].isalnum()
    assert m["blender_version_min"] == "4.2.0"
    assert m["license"] == ["SPDX:GPL-3.0-or-later"]
    assert m["tags"] == ["Animation"]
    assert set(m["permissions"]) == {"files"}
    # wheels/platforms are only written into the staged copy by the build script.
    assert "wheels" not in m and "platforms" not in m


def test_cli_found_from_bpy_wheel():
    cli = be.find_extension_cli()
    assert cli.name == "blender_ext.py" and cli.is_file()
    assert be.find_valid_tags() is not None
    import bpy  # noqa: F401  (after import, bpy.__file__ moves: the lookup must still work)
    assert be.find_extension_cli() == cli


# --------------------------------------------------------------------------------------
# Build + validate
# --------------------------------------------------------------------------------------

@pytest.mark.slow
def test_build_archive_contents(built):
    with zipfile.ZipFile(built) as zf:
        names = set(zf.namelist())
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    assert {"blender_manifest.toml", "__init__.py", "ui/__init__.py", "ui/preferences.py"} <= names
    assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
    assert not any(n.startswith("wheels/") for n in names)
    assert manifest["id"] == "articula" and "wheels" not in manifest
    # The archive itself passes the CLI's validation.
    proc = be.run_cli("validate", str(built))
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _staged(tmp_path) -> Path:
    return be.stage(tmp_path / "stage")


def test_validate_accepts_staged_source(tmp_path):
    staged = _staged(tmp_path)
    assert (staged / "__init__.py").is_file() and (staged / "blender_manifest.toml").is_file()
    proc = be.run_cli("validate", *be._tags_args(), str(staged))
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.parametrize("breakage, needle", [
    (lambda s: s.replace('id = "articula"\n', ""), "id"),
    (lambda s: s.replace('tagline = "', 'tagline = "Ends with a period.'), "tagline"),
    (lambda s: s.replace('blender_version_min = "4.2.0"', 'blender_version_min = "four"'),
     "blender_version_min"),
    (lambda s: s.replace('tags = ["Animation"]', 'tags = ["NoSuchTag"]'), "NoSuchTag"),
])
def test_validate_rejects_broken_manifest(tmp_path, breakage, needle):
    staged = _staged(tmp_path)
    path = staged / "blender_manifest.toml"
    original = path.read_text()
    broken = breakage(original)
    assert broken != original, "the breakage did not apply: manifest layout changed?"
    path.write_text(broken)
    proc = be.run_cli("validate", *be._tags_args(), str(staged))
    assert proc.returncode != 0, proc.stdout
    assert needle in proc.stdout + proc.stderr
    with pytest.raises(be.BuildError, match="extension CLI failed"):
        be.validate(staged)


def test_staged_manifest_with_wheels_validates(tmp_path):
    """The wheels/platforms lists the build script writes are accepted by the CLI."""
    staged = _staged(tmp_path)
    (staged / "wheels").mkdir()
    name = "joblib-1.6.0-py3-none-any.whl"
    with zipfile.ZipFile(staged / "wheels" / name, "w") as zf:
        zf.writestr("joblib-1.6.0.dist-info/METADATA",
                    "Name: joblib\nRequires-Dist: numpy>=1.2\nRequires-Dist: pytest; extra == 'test'\n")
    be.write_manifest_wheels(staged / "blender_manifest.toml", [f"./wheels/{name}"],
                             ["linux-x64", "windows-x64"])
    with open(staged / "blender_manifest.toml", "rb") as fh:
        m = tomllib.load(fh)
    assert m["wheels"] == [f"./wheels/{name}"] and m["platforms"] == ["linux-x64", "windows-x64"]
    assert m["permissions"]["files"] and m["id"] == "articula"
    be.validate(staged)


def _fake_wheel(folder: Path, dist: str, version: str, requires: list[str], tag="py3-none-any"):
    path = folder / f"{dist}-{version}-{tag}.whl"
    meta = f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n"
    meta += "".join(f"Requires-Dist: {r}\n" for r in requires)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(f"{dist}-{version}.dist-info/METADATA", meta)
    return path


def test_bundle_check(tmp_path):
    """Offline check of the rules applied to downloaded wheels."""
    ok = [
        _fake_wheel(tmp_path, "joblib", "1.6.0", ["cloudpickle>=3.0", "pytest; extra == 'test'"]),
        _fake_wheel(tmp_path, "cloudpickle", "3.1.3", []),
        _fake_wheel(tmp_path, "opencv_python_headless", "4.11.0.86",
                    ['numpy>=1.21.2; python_version >= "3.10"', 'numpy<1; python_version < "3.0"',
                     'pywin32; sys_platform == "win32"']),
    ]
    be.check_bundle(ok, "linux-x64")
    with pytest.raises(be.BuildError, match="pywin32 on windows-x64"):  # marker now true
        be.check_bundle(ok, "windows-x64")
    with pytest.raises(be.BuildError, match="requires cloudpickle"):
        be.check_bundle(ok[:1], "linux-x64")
    numpy2 = _fake_wheel(tmp_path, "opencv_python_headless", "5.1.0.95",
                         ['numpy>=2; python_version >= "3.9"'])
    with pytest.raises(be.BuildError, match="Blender ships numpy"):
        be.check_bundle([numpy2], "macos-arm64")


def test_bundle_holds_what_the_installed_packages_require_at_run_time(tmp_path):
    """The installed dists' run-time requirements (matplotlib's included) pass the bundle check offline."""
    import importlib.metadata

    wheels = []
    for name in (*be.BINARY_PACKAGES, *be.PURE_PACKAGES):
        dist = importlib.metadata.distribution(name)
        wheels.append(_fake_wheel(tmp_path, name.replace("-", "_"), dist.version, dist.requires or []))
    for platform in ("linux-x64", "windows-x64", "macos-arm64"):
        be.check_bundle(wheels, platform)
    assert "matplotlib" in be.BINARY_PACKAGES


def test_bundled_wheels_are_the_locked_and_installed_versions(tmp_path):
    """The extension bundles requirements.lock's versions: the ones set-up installed and the suite tests."""
    import importlib.metadata

    for requirement in be.default_requirements():
        name, version = requirement.split("==")
        assert importlib.metadata.version(name) == version, name
    lock = tmp_path / "requirements.lock"
    lock.write_text("scipy==1.0 \\\n    --hash=sha256:00\n")
    with pytest.raises(be.BuildError, match="no pinned version of scikit-learn"):
        be.default_requirements(lock=lock)
    with pytest.raises(be.BuildError, match="cannot read the lock file"):
        be.default_requirements(lock=tmp_path / "absent.lock")


def test_cli_usage_errors(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "--no-wheels", "--platform", "linux-x64",
                           "--output-dir", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2 and "--platform only applies" in proc.stderr
    proc = subprocess.run([sys.executable, str(SCRIPT), "--platform", "amiga-68k"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "invalid choice" in proc.stderr
    with pytest.raises(be.BuildError, match="needs wheels"):
        be.build(tmp_path, wheels=False, split_platforms=True)


# --------------------------------------------------------------------------------------
# Install into Blender
# --------------------------------------------------------------------------------------

@pytest.mark.slow
def test_install_enables_addon(built, tmp_path):
    resources = tmp_path / "blender_user"
    resources.mkdir()
    r = _install(built, resources)
    log = r["log"]
    assert r["operator"] == ["FINISHED"] and r["error"] is None, log
    # FINISHED is returned even when enabling fails: the enabled state is what counts.
    assert ADDON_MODULE in r["addons"], log
    assert r["check"] == [True, True], log  # (loaded_default, loaded_state)
    assert r["panel"], log
    assert r["prefs"] == {
        "type": "ArticulaPreferences",
        "default_render_backend": "fast",
        "worker_processes": 1,
        "output_folder": "",
        "backends": ["fast", "blender"],
    }, log
    assert r["version"] == _manifest_version()
    # Installed where the temporary user resources say, nowhere else.
    installed = resources / "extensions" / "user_default" / "articula"
    assert Path(r["repo_dir"]).resolve() == installed.parent.resolve()
    for rel in ("__init__.py", "blender_manifest.toml", "ui/__init__.py", "ui/preferences.py"):
        assert (installed / rel).is_file(), rel
    # Unregisters cleanly.
    assert r["panel_after_disable"] is False and r["enabled_after_disable"] is False, log


@pytest.mark.slow
def test_install_check_detects_a_broken_addon(tmp_path):
    """Proves the install test can fail: an add-on whose register() raises is not enabled."""
    staged = _staged(tmp_path)
    init = staged / "ui" / "__init__.py"
    init.write_text(init.read_text() + "\n\ndef register():\n    raise RuntimeError('boom')\n")
    out = tmp_path / "out"
    out.mkdir()
    proc = be.run_cli("build", "--source-dir", str(staged), "--output-dir", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    resources = tmp_path / "blender_user"
    resources.mkdir()
    r = _install(out / f"articula-{_manifest_version()}.zip", resources)
    # Depending on how enabling fails the operator returns FINISHED or raises; only the
    # enabled state is reliable.
    assert ADDON_MODULE not in r["addons"], r["log"]
    assert r["panel"] is False
    assert "boom" in r["log"]
