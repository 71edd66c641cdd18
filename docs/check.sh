#!/usr/bin/env bash
# Build the documentation with warnings as errors. This executes every
# notebook in docs/notebooks/ and docs/solutions/ and every executable page
# (myst-nb, nb_execution_mode = "force", 300 s per notebook): a failing cell,
# a broken reference or a public name missing from docs/api.md fails the build.
#
# Then docs/check_site.py checks that the site is self-contained: no built page
# loads anything from another host (static check, everywhere), and a few key
# pages render in headless Chromium with their math typeset and no console
# errors (where chromium + chromedriver are installed; required under CI=true).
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
python docs/check_site.py "$out"
