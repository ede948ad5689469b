"""docs/design.md is where comments point: its sections exist, and every pointer into it names one.

Comments and docstrings cite the design notes as ``docs/design.md, <Section>`` and markdown pages
link ``design.md#<anchor>``; a renamed or misspelt section would leave them pointing at nothing.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DESIGN = REPO / "docs" / "design.md"

#: The top-level sections, in order (code and docs point to them by these names).
SECTIONS = (
    "Conventions",
    "Layers",
    "Data flow",
    "Network",
    "Visibility and labels",
    "Metrics and protocols",
    "BOP formats",
    "Extending",
)

#: A line break inside a comment or docstring, with the next line's comment marker.
_BREAK = r"\n[ \t]*(?:#:?|//[/!]?|\*)?[ \t]*"
#: ``docs/design.md, Network`` / ``docs/design.md (Network)`` / ``docs/design.md: Network``, the
#: file name also in backticks, the section name also quoted or wrapped onto the next line.
POINTER = re.compile(
    rf"docs/design\.md`{{0,2}}(?:,| \(|:)[ \t]*(?:{_BREAK})?[\"'“]?"
    rf"([A-Z][A-Za-z]*(?:(?:[ \t]|{_BREAK})[a-z]+)*)"
)
LINK = re.compile(r"design\.md#([a-z0-9-]+)")
SOURCES = ("python", "crates", "tests", "benchmarks", "scripts", "configs", "docs")
SUFFIXES = {".py", ".pyi", ".rs", ".toml", ".yaml", ".yml", ".md", ".sh"}


def headings(level: str) -> list[str]:
    lines = DESIGN.read_text(encoding="utf-8").splitlines()
    return [line[len(level) + 1 :].strip() for line in lines if line.startswith(level + " ")]


def anchor(title: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^a-z0-9 -]", "", title.lower()).replace(" ", "-")


def source_files() -> list[Path]:
    files = [REPO / "README.md"]
    for top in SOURCES:
        files += [p for p in (REPO / top).rglob("*") if p.suffix in SUFFIXES and "target" not in p.parts]
    return sorted(files)


def test_design_has_the_sections_in_order():
    assert tuple(headings("##")) == SECTIONS


def test_every_pointer_into_design_names_a_section():
    bad = []
    for path in source_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for m in POINTER.finditer(text):
            name = " ".join(re.sub(_BREAK, " ", m.group(1)).split())
            if not any(name.startswith(s) for s in SECTIONS):
                line = text.count("\n", 0, m.start()) + 1
                bad.append(f"{path.relative_to(REPO)}:{line}: {m.group(0)!r}")
    assert not bad, "pointers to no section of docs/design.md:\n" + "\n".join(bad)


def test_every_link_into_design_has_its_anchor():
    anchors = {anchor(h) for h in headings("##") + headings("###")}
    bad = []
    for path in source_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for m in LINK.finditer(text):
            if m.group(1) not in anchors:
                bad.append(f"{path.relative_to(REPO)}: #{m.group(1)}")
    assert not bad, f"links to missing anchors of docs/design.md (have {sorted(anchors)}):\n" + "\n".join(bad)


def test_readme_links_the_design_notes():
    assert "(docs/design.md)" in (REPO / "README.md").read_text()
