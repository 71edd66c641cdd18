"""``python -m formation_blocks.viz.diagram_view [folder]``: redraw the documentation's diagrams."""

import sys

from formation_blocks.analysis.diagrams import save_thesis_diagrams

for path in save_thesis_diagrams(*sys.argv[1:2]):
    print(path)
