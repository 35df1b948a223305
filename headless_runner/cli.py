"""The runner's one argument parser and entry point; the commands live in ``headless_runner/commands/``.

Every module there registers its own command (:func:`headless_runner.commands.add_commands`), so
adding a command never touches this file.
"""

import argparse
import errno
import sys

PROG = "articula"
WRITE_ERRORS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT, errno.EFBIG}
"""OSErrors that mean an output cannot be written: exit 2 with one line, like bad input."""


def _parser():
    from .commands import add_commands

    parser = argparse.ArgumentParser(
        prog=PROG, description="Articula: human motion analysis with articulated models, headless.",
        epilog="Inside Blender: blender -b [file.blend] --python headless_runner/run.py -- CMD ...")
    add_commands(parser.add_subparsers(dest="command", metavar="CMD", required=True))
    return parser


def main(argv=None):
    """Run one command; returns the exit status (0 ok, 2 bad input or an output that cannot be written)."""
    parser = _parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    from addon.body.errors import InputError

    from .arguments import check_outputs

    try:
        check_outputs(args)
        return args.handler(args, getattr(args, "command_parser", parser))
    except InputError as error:
        print(f"{PROG} {args.command}: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        if error.errno not in WRITE_ERRORS:
            raise
        print(f"{PROG} {args.command}: error: {error.filename or 'output'}: cannot write: {error.strerror}",
              file=sys.stderr)
        return 2


def progress(message):
    """One progress line on stdout, the same for every command."""
    print(f"[{PROG}] {message}", flush=True)
