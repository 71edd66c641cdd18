"""``python -m formation_blocks.scenario --docs``: regenerate the key reference of docs/scenarios.md."""

import sys

from formation_blocks.scenario.docs import _docs_page, docs_with_reference

if sys.argv[1:] != ["--docs"]:
    sys.exit("usage: python -m formation_blocks.scenario --docs   (rewrites docs/scenarios.md)")
page = _docs_page()
page.write_text(docs_with_reference(page.read_text(encoding="utf-8")), encoding="utf-8")
print(f"{page}: key reference regenerated")
