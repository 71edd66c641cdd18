"""``python -m formation_blocks`` is the ``formation-blocks`` command."""

import sys

from formation_blocks.analysis.cli import main

sys.exit(main())
