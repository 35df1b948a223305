"""The runner's commands, one module each, and their registry.

A command module has ``register(subparsers)``: it adds its sub-parser and sets
``handler=function(args, parser) -> int`` and ``command_parser=<its sub-parser>`` through
``set_defaults``, so usage errors show the command's own usage.  :func:`add_commands` registers
every module of this package in name order, so adding a command is one new module here (and its test).
"""

import importlib
import pkgutil


def command_modules():
    """The command modules of this package, in name order."""
    return [importlib.import_module(f"{__name__}.{info.name}")
            for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name)]


def add_commands(subparsers):
    """Register every command on ``subparsers``."""
    for module in command_modules():
        module.register(subparsers)
