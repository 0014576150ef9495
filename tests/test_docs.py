"""The knowledge the code relies on ships with it.

Comments, docstrings, specs and the README cite the repository's own pages (``docs/fidelity.md``,
``docs/pitfalls.md``) by section, never notes that live outside the repository or an issue
tracker's numbers, which a reader of a copy of the code cannot follow. Every
``docs/<page>.md#<anchor>`` cited anywhere must be a heading of that page, so that a renamed
section cannot leave dangling citations behind.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"

SCANNED_DIRS = ("m3l", "scripts", "benchmarks", "experiments", "tests", "profiles", "examples")
SCANNED_FILES = ("README.md", "Snakefile")
SUFFIXES = {".py", ".sh", ".yaml", ".yml", ".md", ".toml", ".txt", ".cfg"}
# docs/evidence/ is a record of past runs, kept as it was written; this file spells the patterns.
NOT_SCANNED = {Path("tests/test_docs.py")}

# Citations that must not appear: what each pattern catches, and why it is wrong.
FORBIDDEN = [
    (re.compile(r"\bREFERENCE\b"), "a section of private reference notes (cite docs/fidelity.md)"),
    (re.compile(r"\bECOSYSTEM\b"), "private ecosystem notes (cite docs/pitfalls.md)"),
    (re.compile(r"\.\./shared\b"), "a document outside the repository"),
    (re.compile(r"\b[Ii]ssues?\s*#?\d+"), "a tracker issue"),
    (re.compile(r"(?:(?<=\s)|(?<=\())#\d{1,5}\b"), "a tracker issue or pull request number"),
    (re.compile(r"\b(?:PR|[Pp]ull request)\s*#?\d+"), "a pull request"),
    (re.compile(r"/(?:issues|pull)/\d+"), "a tracker URL"),
]

# Exceptions, file -> exact line fragments let through (anything else in the file is checked as
# everywhere else). Empty: keep it so.
ALLOWED: dict[str, tuple[str, ...]] = {
}

DOC_LINK = re.compile(r"docs/([\w./-]+?\.md)(?:#([\w-]+))?")
RELATIVE_LINK = re.compile(r"\]\((?!https?:|/)([\w./-]*?\.md)?(?:#([\w-]+))?\)")


def scanned_files() -> list[Path]:
    files = [REPO / name for name in SCANNED_FILES]
    for folder in SCANNED_DIRS:
        files += [p for p in sorted((REPO / folder).rglob("*"))
                  if p.is_file() and p.suffix in SUFFIXES and "__pycache__" not in p.parts]
    files += sorted(DOCS.glob("*.md"))
    return [p for p in files if p.relative_to(REPO) not in NOT_SCANNED]


def github_anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lowercase, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Anchors of every heading of a markdown page (outside code blocks), duplicates numbered."""
    found: set[str] = set()
    fenced = False
    for line in page.read_text().splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        match = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if match and not fenced:
            base = slug = github_anchor(match.group(1))
            n = 0
            while slug in found:
                n += 1
                slug = f"{base}-{n}"
            found.add(slug)
    return found


def test_github_anchor_rule():
    assert github_anchor("Reconstruction loss") == "reconstruction-loss"
    assert github_anchor("MuJoCo version drift") == "mujoco-version-drift"
    assert github_anchor("Snakemake: output deletion (`done.json`)") == "snakemake-output-deletion-donejson"
    assert github_anchor("Hyper-parameters") == "hyper-parameters"


def test_no_citation_of_private_notes_or_tracker_issues():
    bad = []
    for path in scanned_files():
        rel = path.relative_to(REPO).as_posix()
        allowed = ALLOWED.get(rel, ())
        lines = path.read_text(errors="replace").splitlines()
        for number, (line, following) in enumerate(zip(lines, lines[1:] + [""]), 1):
            if any(fragment in line for fragment in allowed):
                continue
            # A citation wrapped across two lines ("... (issue\n# 11: ...") is caught on the
            # first: the next line joins it without its comment marker or indentation.
            joined = f"{line} {following.lstrip().lstrip('#').lstrip()}"
            for pattern, what in FORBIDDEN:
                match = pattern.search(joined)
                if match and match.start() < len(line):
                    bad.append(f"{rel}:{number}: {match.group(0)!r} cites {what}: {line.strip()[:120]}")
    assert not bad, "\n".join(bad)


def test_every_cited_docs_page_and_anchor_exists():
    pages: dict[Path, set[str]] = {}
    bad = []
    for path in scanned_files():
        rel = path.relative_to(REPO).as_posix()
        text = path.read_text(errors="replace")
        cites = [(DOCS / m.group(1), m.group(2)) for m in DOC_LINK.finditer(text)]
        if path.parent == DOCS:  # links between the pages: (pitfalls.md#resume), (#masking)
            cites += [(DOCS / (m.group(1) or path.name), m.group(2)) for m in RELATIVE_LINK.finditer(text)]
        for page, anchor in cites:
            if not page.is_file():
                bad.append(f"{rel}: cites {page.relative_to(REPO)}, which does not exist")
            elif anchor is not None:
                if page not in pages:
                    pages[page] = anchors(page)
                if anchor not in pages[page]:
                    bad.append(f"{rel}: cites {page.relative_to(REPO)}#{anchor}, no such heading "
                               f"(headings: {', '.join(sorted(pages[page]))})")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("page", ["fidelity.md", "pitfalls.md"])
def test_the_pages_exist_and_name_their_sources(page):
    text = (DOCS / page).read_text()
    assert anchors(DOCS / page), f"docs/{page} has no sections"
    if page == "fidelity.md":  # the release's commits, so that every claim can be checked
        assert "ec9786b" in text and "f131d49" in text


def test_allow_list_names_existing_files():
    for rel in ALLOWED:
        assert (REPO / rel).is_file(), f"ALLOWED names {rel}, which does not exist"
