"""Every document the repository cites exists under docs/, with the anchor it names.

Scanned: the tracked *.py, *.md, *.toml files and Makefiles (`git ls-files`; a directory walk
where git or the repository metadata is missing). What counts as a citation:

* `docs/NAME.md`, optionally with `#anchor`: docs/NAME.md must exist and, with an anchor, hold
  it, either as an explicit `<a id="...">` / `<a name="...">` or as the GitHub slug of one of
  its headings;
* inside docs/, Markdown links `(NAME.md#anchor)` and `(#anchor)`, resolved in docs/;
* a bare `NAME.md` (no directory): allowed only for a file of that name in the citing file's
  own directory or at the root (README.md); anywhere else it must be written `docs/NAME.md`,
  so that it can be found from any file;
* "paper-notes" in any form ("paper-notes item N", "paper-notes section N", ...): the notes are
  not part of the repository; the corrections they number are docs/physics.md#item-1 .. 11;
* "erratum N" / "errata N": must carry its `docs/physics.md#item-N` next to it.

And no tracked file may point at documents outside the repository (the two strings in OUTSIDE
below).
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SELF = Path(__file__).resolve()

# spelled in pieces so that this file does not contain what it looks for
OUTSIDE = ("../" + "shared", "shared" + "/docs")
NOTES = "paper" + "-notes"

SKIP_DIRS = {".git", ".venv", "venv", "out", "build", "dist", "node_modules", "__pycache__",
             ".pytest_cache", ".hypothesis"}

DOC_PATH_RE = re.compile(r"(?<![\w.-])docs/([\w.-]+?\.md)(#[\w-]+)?")
MD_LINK_RE = re.compile(r"\]\(\s*([\w.-]+\.md)?(#[\w-]+)?\s*\)")
BARE_MD_RE = re.compile(r"(?<![\w./-])([\w-]+\.md)\b")
NOTES_RE = re.compile(r"\b" + NOTES + r"\b[^\n]{0,40}", re.IGNORECASE)
ERRATUM_RE = re.compile(r"\berrat(?:um|a)\s+(\d+)", re.IGNORECASE)
ERRATUM_WINDOW = 80  # characters after "erratum N" in which its docs/physics.md#item-N must stand
ANCHOR_TAG_RE = re.compile(r"<a\s+(?:id|name)\s*=\s*\"([^\"]+)\"", re.IGNORECASE)
HEADING_RE = re.compile(r"^ {0,3}#{1,6}\s+(.*?)\s*#*\s*$")
FENCE_RE = re.compile(r"^ {0,3}(```|~~~)")


def _wanted(rel: str) -> bool:
    name = rel.rsplit("/", 1)[-1]
    return name == "Makefile" or name.endswith((".py", ".md", ".toml"))


def tracked_files() -> list[Path]:
    """The repository's tracked files of the scanned kinds (this test file excluded)."""
    rels: list[str] | None = None
    try:
        res = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, timeout=60)
        if res.returncode == 0:
            rels = [r for r in res.stdout.decode("utf-8", "replace").split("\0") if r]
    except (OSError, subprocess.SubprocessError):
        rels = None
    if rels is None:
        rels = []
        for dirpath, dirnames, filenames in os.walk(ROOT):
            dirnames[:] = [d for d in dirnames if d not in SKIP_DIRS and not d.endswith(".egg-info")]
            for f in filenames:
                rels.append(Path(dirpath, f).relative_to(ROOT).as_posix())
    paths = [ROOT / r for r in rels if _wanted(r)]
    return sorted(p for p in paths if p.is_file() and p.resolve() != SELF)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: rendered text, lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)   # links and images: their text
    text = re.sub(r"<[^>]+>", "", text)                         # inline HTML
    text = text.replace("`", "").strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors_of(path: Path) -> set[str]:
    """Explicit anchors and heading slugs of a Markdown file (numbered like GitHub's duplicates)."""
    found: set[str] = set()
    seen: dict[str, int] = {}
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE_RE.match(line):
            fenced = not fenced
            continue
        if fenced:
            continue
        found.update(ANCHOR_TAG_RE.findall(line))
        m = HEADING_RE.match(line)
        if m:
            base = slug(m.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            found.add(base if n == 0 else f"{base}-{n}")
    return found


_anchor_cache: dict[Path, set[str]] = {}


def _check_target(doc: Path, anchor: str | None, where: str, problems: list[str]) -> None:
    rel = doc.relative_to(ROOT).as_posix() if doc.is_relative_to(ROOT) else str(doc)
    if not doc.is_file():
        problems.append(f"{where}: cites {rel}, which does not exist")
        return
    if anchor:
        if doc not in _anchor_cache:
            _anchor_cache[doc] = anchors_of(doc)
        if anchor.lstrip("#") not in _anchor_cache[doc]:
            problems.append(f"{where}: cites {rel}{anchor}, but {rel} has no such anchor")


def _line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def reference_problems(files: list[Path]) -> list[str]:
    problems: list[str] = []
    root_names = {p.name for p in ROOT.iterdir() if p.is_file()}
    for path in files:
        text = path.read_text(encoding="utf-8", errors="replace")
        rel = path.relative_to(ROOT).as_posix()
        in_docs = path.parent == DOCS

        def where(pos: int) -> str:
            return f"{rel}:{_line_of(text, pos)}"  # noqa: B023 (called in this iteration only)

        for m in DOC_PATH_RE.finditer(text):
            _check_target(DOCS / m.group(1), m.group(2), where(m.start()), problems)
        if path.suffix == ".md" and in_docs:
            for m in MD_LINK_RE.finditer(text):
                name, anchor = m.group(1), m.group(2)
                if name is None and anchor is None:
                    continue
                _check_target(DOCS / name if name else path, anchor, where(m.start()), problems)
        local_names = {p.name for p in path.parent.iterdir() if p.is_file()}
        for m in BARE_MD_RE.finditer(text):
            name = m.group(1)
            if name in local_names or name in root_names:
                continue
            if in_docs:  # a page naming a sibling page that is not there (yet)
                _check_target(DOCS / name, None, where(m.start()), problems)
                continue
            hint = f"write docs/{name}" if (DOCS / name).is_file() else "no such document in the repository"
            problems.append(f"{where(m.start())}: bare document name {name!r} ({hint})")
        for m in NOTES_RE.finditer(text):
            problems.append(f"{where(m.start())}: cites {m.group(0).strip()!r}; the corrections "
                            "are docs/physics.md#item-N, the rest of that material is docs/physics.md")
        for m in ERRATUM_RE.finditer(text):
            n = m.group(1)
            window = text[m.end():m.end() + ERRATUM_WINDOW]
            if f"docs/physics.md#item-{n}" not in window and f"physics.md#item-{n}" not in window:
                problems.append(f"{where(m.start())}: {m.group(0)!r} without its docs/physics.md#item-{n}")
    return list(dict.fromkeys(problems))  # one line per problem and place


def test_scan_finds_files() -> None:
    names = {p.relative_to(ROOT).as_posix() for p in tracked_files()}
    assert "README.md" in names and "pyproject.toml" in names


def test_physics_items_are_numbered_one_to_eleven() -> None:
    anchors = anchors_of(DOCS / "physics.md")
    assert {f"item-{n}" for n in range(1, 12)} <= anchors


def test_cited_documents_and_anchors_exist() -> None:
    problems = reference_problems(tracked_files())
    assert not problems, f"{len(problems)} unresolved document citations:\n" + "\n".join(problems)


def test_no_reference_outside_the_repository() -> None:
    hits = []
    for path in tracked_files():
        for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            for s in OUTSIDE:
                if s in line:
                    hits.append(f"{path.relative_to(ROOT).as_posix()}:{n}: {s!r}")
    assert not hits, "references outside the repository:\n" + "\n".join(hits)


def test_the_checker_itself() -> None:
    """The patterns on small cases, so a silent regex change cannot make the scan pass."""
    assert slug("1. Road: ISO 8608 with the reference `n0`") == "1-road-iso-8608-with-the-reference-n0"
    assert DOC_PATH_RE.search("see docs/physics.md#item-4.").groups() == ("physics.md", "#item-4")
    assert BARE_MD_RE.search("(architecture.md, contracts)").group(1) == "architecture.md"
    assert BARE_MD_RE.search("docs/architecture.md") is None
    assert NOTES_RE.search(f"({NOTES} item 6)")
    assert ERRATUM_RE.search("erratum 3: v|v|") and not ERRATUM_RE.search('CONVENTIONS = ("erratum1",)')
