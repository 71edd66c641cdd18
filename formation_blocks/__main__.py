"""``python -m formation_blocks`` is the ``formation-blocks`` command."""

import sys

from .analysis.cli import main

sys.exit(main())
