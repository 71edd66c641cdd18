"""``python -m formation_blocks`` is the ``formation-blocks`` command."""

import sys

from .cli import main

sys.exit(main())
