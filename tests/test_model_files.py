"""The repository's own files: the MJCF models are well-formed XML for strict parsers (not only
for MuJoCo's), and the documentation's links and ``docs/`` paths name files that exist."""

from __future__ import annotations

import re
import unicodedata
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
MJCF_FILES = ("models/tiltquad.xml", "models/scene.xml")
#: The Markdown pages whose relative links must resolve.
PAGES = sorted([REPO / "README.md", *(REPO / "docs").glob("*.md")])
#: Where a ``docs/...`` path may be written: every text file of the package, its tests, scripts,
#: models, docs and build files.
TEXT_ROOTS = ("tiltquad", "tests", "scripts", "models", "docs", ".ci")
TEXT_FILES = ("README.md", "pyproject.toml", "Makefile")
TEXT_SUFFIXES = {".py", ".md", ".xml", ".toml", ".txt", ".cfg", ".ini", ".yml", ".yaml", ""}

LINK = re.compile(r"\[[^\]\n]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
CODE_SPAN = re.compile(r"`[^`\n]*`")
HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t#]*$", re.M)
DOCS_PATH = re.compile(r"(?<![\w/.-])docs/[\w.-]+(?:/[\w.-]+)*")


class _CommentRecorder(ET.TreeBuilder):
    """A tree builder that also keeps the text of every comment, the ones outside the root
    element included."""

    def __init__(self) -> None:
        super().__init__()
        self.comments: list[str] = []

    def comment(self, text: str) -> None:
        self.comments.append(text)


@pytest.mark.parametrize("name", MJCF_FILES)
def test_mjcf_files_are_well_formed_xml(name: str) -> None:
    """ElementTree (expat, a strict XML parser, as lxml and dm_control's PyMJCF use) reads the
    file, and no comment holds "--", which XML forbids there although MuJoCo accepts it."""
    path = REPO / name
    root = ET.parse(path).getroot()
    assert root.tag == "mujoco", f"{name}: root element is {root.tag!r}, not 'mujoco'"
    recorder = _CommentRecorder()
    parser = ET.XMLParser(target=recorder)
    parser.feed(path.read_bytes())
    parser.close()
    assert recorder.comments, f"{name}: no comment found (the recorder sees none)"
    bad = [c.strip().splitlines()[0] for c in recorder.comments if "--" in c]
    assert not bad, f"{name}: comments holding '--': {bad}"


def _slug(heading: str) -> str:
    """The anchor GitHub gives a Markdown heading: lower case, a link's text instead of the
    link, every character but letters, marks, digits, '_', '-' and spaces dropped, spaces to
    '-'."""
    text = LINK.sub(lambda m: m.group(0)[1:m.group(0).index("](")], heading).lower()
    kept = "".join(c for c in text
                   if c in " -_" or unicodedata.category(c)[0] in "LMN")
    return kept.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    """Every heading anchor of a Markdown page (repeated headings get -1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for heading in HEADING.findall(FENCE.sub("", page.read_text(encoding="utf-8"))):
        slug = _slug(heading)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _links(page: Path) -> list[str]:
    """The link targets of a Markdown page, outside code blocks and code spans."""
    text = CODE_SPAN.sub("", FENCE.sub("", page.read_text(encoding="utf-8")))
    return LINK.findall(text)


def test_the_slug_rule() -> None:
    """The anchor rule on headings of the kinds the pages use."""
    assert _slug("1. The vehicle model (Sect. 2, eqs. (1)–(3))") == \
        "1-the-vehicle-model-sect-2-eqs-13"
    assert _slug("Open point 5: the leakage direction at L = 0") == \
        "open-point-5-the-leakage-direction-at-l--0"
    assert _slug("Allocation: body wrench → tilt angles") == "allocation-body-wrench--tilt-angles"
    assert _slug("The `lift_floor` [option](x.md)") == "the-lift_floor-option"


def test_pages_have_links() -> None:
    """The link check below has something to check: README.md links into docs/."""
    assert any(not t.startswith(("http:", "https:", "#")) for t in _links(REPO / "README.md"))


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_relative_links_resolve(page: Path) -> None:
    """Every relative link of README.md and docs/*.md names an existing file, and its #anchor,
    if any, an existing heading of that file (of the page itself for a bare #anchor)."""
    missing = []
    for target in _links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto: ...
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            missing.append(f"{target} (no file {file.relative_to(REPO)})")
        elif anchor and file.suffix == ".md" and anchor not in _anchors(file):
            missing.append(f"{target} (no heading #{anchor} in {file.relative_to(REPO)})")
    assert not missing, f"{page.relative_to(REPO)}: broken links: {missing}"


def _text_files() -> list[Path]:
    files = [REPO / name for name in TEXT_FILES if (REPO / name).exists()]
    for root in TEXT_ROOTS:
        files += [p for p in sorted((REPO / root).rglob("*"))
                  if p.is_file() and p.suffix in TEXT_SUFFIXES
                  and "__pycache__" not in p.parts and not p.name.startswith(".")]
    return files


def test_docs_paths_in_text_files_exist() -> None:
    """Every ``docs/...`` path written in the repository's text files (code, tests, scripts,
    models, docs) names an existing file or folder."""
    files = _text_files()
    assert any(p.suffix == ".py" for p in files) and any(p.suffix == ".md" for p in files)
    missing = []
    for file in files:
        try:
            text = file.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for match in DOCS_PATH.finditer(text):
            ref = match.group(0).rstrip(".")
            if not (REPO / ref).exists():
                line = text.count("\n", 0, match.start()) + 1
                missing.append(f"{file.relative_to(REPO)}:{line}: {ref}")
    assert not missing, f"paths to missing files in docs/: {missing}"
