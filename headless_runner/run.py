"""Entry point inside Blender: ``blender -b [file.blend] --python headless_runner/run.py -- CMD ...``.

Arguments after ``--`` go to the shared parser; Blender exits with the command's status.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from headless_runner.cli import main  # noqa: E402

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
sys.exit(main(argv))
