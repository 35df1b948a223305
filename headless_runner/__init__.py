"""Headless runner: one argument parser for ``blender -b --python headless_runner/run.py -- CMD``
and ``python -m headless_runner CMD`` (bpy wheel).  It only parses arguments and calls the
same functions as the add-on's UI."""
