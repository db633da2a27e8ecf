"""The README and docs/ pages link only to files that exist (relative links and image paths, anchors stripped)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# [text](target) and ![alt](target); the target ends at the first space or closing parenthesis.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def relative_links(text: str, anchors: bool = False) -> list[str]:
    """The relative targets of a markdown page's links, without their #anchors (with them if ``anchors``)."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold no links
    out = []
    for target in LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.\-]*:", target) or target.startswith("#"):
            continue  # http:, mailto: and in-page anchors
        out.append(target if anchors else target.split("#", 1)[0])
    return out


def heading_anchors(text: str) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
            for h in re.findall(r"^#+ (.*)$", text, flags=re.M)}


def test_the_docs_pages_exist():
    names = {p.name for p in PAGES}
    assert {"theory.md", "reproduction.md", "robustness.md", "speed.md", "reliability.md"} <= names


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_points_to_an_existing_file(page):
    missing = [t for t in relative_links(page.read_text()) if not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(ROOT)}: {missing}"


def test_the_link_finder_finds_links_and_skips_urls():
    text = "[a](docs/x.md#y) ![b](fig.png) [c](https://example.org) [d](#local)\n```\n[e](inside.md)\n```"
    assert relative_links(text) == ["docs/x.md", "fig.png"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_anchor_into_a_page_names_one_of_its_headings(page):
    bad = []
    for target in relative_links(page.read_text(), anchors=True):
        if "#" in target and target.split("#", 1)[0].endswith(".md"):
            path, anchor = target.split("#", 1)
            if anchor not in heading_anchors((page.parent / path).read_text()):
                bad.append(target)
    assert not bad, f"{page.relative_to(ROOT)}: {bad}"


def test_heading_anchors_follow_github():
    assert heading_anchors("## `sampled-cbf`: safe at every instant\n## RC-CBF over 120 s") == {
        "sampled-cbf-safe-at-every-instant", "rc-cbf-over-120-s"}


@pytest.mark.parametrize("page", PAGES[1:], ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_repository_path_a_docs_page_names_exists(page):
    # As the README's (tests/test_user_view.py): paths in code quotes, from the repository's root.
    paths = re.findall(r"`((?:rcbf|bench|tests|recordings|models)/[\w/.\-]+\.\w+)", page.read_text())
    assert not [p for p in paths if not (ROOT / p).exists()]
