"""``python -m headless_runner CMD ...`` with the bpy wheel."""

import sys

from .cli import main

sys.exit(main())
