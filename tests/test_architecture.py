"""The floor plan, read from the source (ast, nothing imported): the pure floors and the runner never
import bpy or mathutils (the runner reaches Blender through addon.blender only), the floors never
import the Blender adapter, and the UI never opens, resets or edits bpy.data itself."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE_FLOORS = ("addon/body", "addon/tracking", "addon/recognition", "addon/segmentation", "addon/reports")
BLENDER_MODULES = {"bpy", "bpy_extras", "mathutils", "gpu"}


def modules(*folders):
    return sorted(p for folder in folders for p in (ROOT / folder).rglob("*.py"))


def imported(path):
    """(absolute top-level module, line) of every import in ``path``; relative imports resolved."""
    package = path.relative_to(ROOT).with_suffix("").parts[:-1]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                names = [".".join((*base, node.module or a.name)) for a in node.names]
            else:
                names = [node.module]
            for name in names:
                yield name, node.lineno


def test_the_walk_covers_the_floors_and_the_runner():
    names = {p.relative_to(ROOT).as_posix() for p in modules(*PURE_FLOORS, "headless_runner")}
    assert {"addon/tracking/run.py", "addon/body/pose_files.py", "headless_runner/cli.py",
            "headless_runner/commands/track.py", "addon/reports/html.py"} <= names


@pytest.mark.parametrize("path", modules(*PURE_FLOORS, "headless_runner"), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_bpy_or_mathutils_below_the_adapter(path):
    floor = not path.relative_to(ROOT).as_posix().startswith("headless_runner")
    wrong = [f"{name} (line {line})" for name, line in imported(path)
             if name.split(".")[0] in BLENDER_MODULES or (floor and name.startswith("addon.blender"))]
    assert not wrong, f"{path.relative_to(ROOT)} imports {', '.join(wrong)}"


@pytest.mark.parametrize("path", modules("addon/ui"), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_the_ui_reaches_files_and_data_blocks_through_the_adapter(path):
    calls = [f"{ast.unparse(node)} (line {node.lineno})" for node in ast.walk(ast.parse(path.read_text()))
             if isinstance(node, ast.Attribute) and ast.unparse(node) in ("bpy.data", "bpy.ops.wm")]
    assert not calls, f"{path.relative_to(ROOT)} uses {', '.join(calls)}: go through addon.blender.commands"
