"""Cross-references between the docs: a reference to another page's section names one that page has.

The benchmark pages grow at the top, so "the top section" of a page names another section each time
one is added; a reference names its section by title instead, and this test keeps the titles honest.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(ROOT.glob("docs/*.md")) + [ROOT / "README.md"]
REFERENCE = re.compile(r'`(docs/[\w.-]+\.md)`,? (?:the )?section "([^"]+)"')


def _titles(page: Path) -> list[str]:
    return [line.lstrip("#").strip() for line in page.read_text().splitlines() if line.startswith("#")]


def test_every_named_section_of_another_page_exists():
    titles = {str(p.relative_to(ROOT)): _titles(p) for p in PAGES}
    found, missing = 0, []
    for page in PAGES:
        text = " ".join(page.read_text().split())  # a reference may break across lines
        for doc, name in REFERENCE.findall(text):
            found += 1
            if not any(title.startswith(name) for title in titles.get(doc, [])):
                missing.append(f"{page.relative_to(ROOT)}: {doc}, section {name!r}")
    assert found >= 30, "no section references were read: has their form changed?"
    assert not missing, "references to sections that do not exist:\n" + "\n".join(missing)


def test_no_page_points_at_the_top_section_of_another():
    stale = [f"{p.relative_to(ROOT)}:{i}" for p in PAGES for i, line in enumerate(p.read_text().splitlines(), 1)
             if re.search(r"\btop sections?\b", line)]
    assert not stale, "name the section instead of 'top section': " + ", ".join(stale)
