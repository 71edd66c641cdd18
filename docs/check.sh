#!/usr/bin/env bash
# Build the documentation with warnings as errors. This executes every
# notebook in docs/notebooks/ and every executable page (myst-nb,
# nb_execution_mode = "force", 120 s per notebook): a failing cell, a broken
# reference or a public name missing from docs/api.md fails the build.
#
# Usage (from anywhere, in an environment with `pip install -e '.[docs]'`):
#   bash docs/check.sh            # build into docs/_build/html
#   bash docs/check.sh OUTDIR     # build elsewhere
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-docs/_build/html}"
export PYDEVD_DISABLE_FILE_VALIDATION=1  # quiet the kernel's debugger warning
start=$(date +%s)
python -m sphinx -W --keep-going -b html docs "$out"
echo "docs: built $out in $(( $(date +%s) - start )) s (notebooks executed)"
