"""The README stays a short entry page, and the documentation's relative links resolve.

Links are read with markdown-it-py (a CommonMark parser), so links inside code spans and
code blocks are not links, and reference-style links count like inline ones."""

from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest
from markdown_it import MarkdownIt

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]


def links(text: str) -> list[str]:
    """Every link target and image source of a markdown text, in order."""
    found = []

    def walk(tokens):
        for t in tokens:
            if t.type == "link_open":
                found.append(t.attrGet("href"))
            elif t.type == "image":
                found.append(t.attrGet("src"))
            if t.children:
                walk(t.children)

    walk(MarkdownIt("commonmark").parse(text))
    return found


def local_target(page: Path, href: str) -> Path | None:
    """The file a relative link points to, or None for URLs and in-page anchors."""
    parts = urlsplit(href)
    if parts.scheme or parts.netloc or not parts.path:
        return None
    return (page.parent / unquote(parts.path)).resolve()


def test_link_extraction_sees_links_and_images_but_not_code():
    text = "[a](x.md) ![b](y.png) `[c](z.md)` [d][r] <https://e.org>\n\n    [f](w.md)\n\n[r]: v.md#part\n"
    assert links(text) == ["x.md", "y.png", "v.md#part", "https://e.org"]
    page = ROOT / "docs" / "p.md"
    assert local_target(page, "v.md#part") == ROOT / "docs" / "v.md"
    assert local_target(page, "../README.md") == README
    assert local_target(page, "https://viser.studio") is None and local_target(page, "#section") is None


def test_readme_is_at_most_300_lines():
    n = len(README.read_text().splitlines())
    assert n <= 300, f"README.md has {n} lines; move detail to a page in docs/ and link it"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve_to_files_in_the_repository(page):
    broken = []
    for href in links(page.read_text()):
        target = local_target(page, href)
        if target is None:
            continue
        if not target.is_relative_to(ROOT):
            broken.append(f"{href} (outside the repository)")
        elif not target.is_file():
            broken.append(f"{href} (no such file)")
    assert not broken, f"{page.relative_to(ROOT)}: broken links: {broken}"


def test_every_docs_page_is_linked_from_another_page():
    targets = {p: {local_target(p, h) for h in links(p.read_text())} for p in PAGES}
    orphans = [str(p.relative_to(ROOT)) for p in PAGES[1:]
               if not any(p.resolve() in t for q, t in targets.items() if q != p)]
    assert not orphans, f"pages no other page links to: {orphans}"
