"""The design notes the code cites are in the repo: every ``docs/<name>.md`` (and section
``§N`` of it) named in code, data, tests or docs exists, and nothing cites the notes by the
names they had outside the repo."""
from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ROOTS = ("ecu", "plant", "hil_sim", "tools", "tests", "dbc", "scenarios", "docs")
SUFFIXES = {".py", ".toml", ".md", ".dbc"}
CITE = re.compile(r"(?:docs/)?\b(design|vehicle|interfaces|lateral-results)\.md\b(?:'s)?(?: \(?§(\d+))?")


def _files():
    yield REPO / "README.md"
    for root in ROOTS:
        for p in (REPO / root).rglob("*"):
            if p.suffix in SUFFIXES and "__pycache__" not in p.parts and p.is_file():
                yield p


def test_no_citation_of_notes_outside_the_repo():
    old = [f"{p.relative_to(REPO)}" for p in _files() if p.name != "test_docs.py"
           and re.search(r"\b(DESIGN|VEHICLE)\.md\b", p.read_text(errors="replace"))]
    assert not old, f"cite docs/design.md or docs/vehicle.md instead: {old}"


def test_every_cited_note_and_section_exists():
    cited = 0
    for p in _files():
        for m in CITE.finditer(p.read_text(errors="replace")):
            doc = REPO / "docs" / f"{m.group(1)}.md"
            assert doc.is_file(), f"{p.relative_to(REPO)} cites {doc.name}, which is not in docs/"
            if m.group(2):
                heads = re.findall(r"^## (\d+)\. ", doc.read_text(), flags=re.M)
                assert m.group(2) in heads, f"{p.relative_to(REPO)} cites {doc.name} §{m.group(2)}"
            cited += 1
    assert cited >= 30
