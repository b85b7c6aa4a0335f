"""README.md and docs/: the front page starts with the two commands, and every relative link resolves.

A link is ``[text](path)`` or ``[text](path#anchor)`` outside code; ``path`` is relative to the
page, and ``#anchor`` must be a heading of the target page under GitHub's slug rules (lower-case,
spaces to '-', punctuation other than '-' and '_' dropped, '-1', '-2', … for repeated headings).
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from support.paths import REPO

PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]

FENCE = re.compile(r"^(```|~~~)")
INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1", re.S)
LINK = re.compile(r"!?\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")


def prose(text: str) -> str:
    """The page without fenced code blocks and inline code spans (links there are not links)."""
    lines, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line.lstrip()):
            fenced = not fenced
            lines.append("")
            continue
        lines.append("" if fenced else line)
    return INLINE_CODE.sub(lambda m: "x" * len(m.group(0)), "\n".join(lines))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading's text."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text only
    text = re.sub(r"<[^>]+>", "", text).strip().lower()
    text = "".join(ch for ch in text if ch.isalnum() or ch in "-_ ")
    return text.replace(" ", "-")


def headings(page: Path) -> list[str]:
    """The text of every heading outside code (with inline code as written)."""
    out, fenced = [], False
    for line in page.read_text().splitlines():
        if FENCE.match(line.lstrip()):
            fenced = not fenced
            continue
        m = None if fenced else HEADING.match(line)
        if m:
            out.append(m.group(2))
    return out


def heading_anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    result = set()
    for text in headings(page):
        base = slug(text)
        n = seen.get(base, 0)
        seen[base] = n + 1
        result.add(base if n == 0 else f"{base}-{n}")
    return result


def relative_links(page: Path) -> list[tuple[int, str]]:
    text = prose(page.read_text())
    links = []
    for m in LINK.finditer(text):
        target = m.group(2)
        if not target or re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, mailto:, …
            continue
        links.append((text.count("\n", 0, m.start()) + 1, target))
    return links


def test_there_are_pages_and_links():
    assert (REPO / "docs" / "README.md") in PAGES
    assert sum(len(relative_links(p)) for p in PAGES) > 20


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(page):
    bad = []
    for line, target in relative_links(page):
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{page.relative_to(REPO)}:{line}: {target}: no such file")
        elif anchor:
            if dest.is_dir() or dest.suffix != ".md":
                bad.append(f"{page.relative_to(REPO)}:{line}: {target}: an anchor into a non-Markdown target")
            elif anchor not in heading_anchors(dest):
                bad.append(f"{page.relative_to(REPO)}:{line}: {target}: no heading with that anchor "
                           f"(there are: {', '.join(sorted(heading_anchors(dest)))})")
    assert not bad, "\n".join(bad)


def test_links_stay_inside_the_repository():
    for page in PAGES:
        for line, target in relative_links(page):
            path = target.partition("#")[0]
            if path:
                dest = (page.parent / path).resolve()
                assert dest == REPO or REPO in dest.parents, f"{page.name}:{line}: {target}"


def test_readme_starts_with_the_two_commands():
    lines = (REPO / "README.md").read_text().splitlines()
    assert lines[0] == "# cbfgen"
    start = next(i for i, line in enumerate(lines) if line.startswith("```"))
    assert all(not line.strip() for line in lines[1:start]), "only the title comes before the commands"
    end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("```"))
    block = [line.split("#")[0].strip() for line in lines[start + 1:end]]
    assert block == ["bash scripts/main.sh", "bash scripts/test.sh"]


def test_every_docs_page_is_listed_in_the_index():
    index = REPO / "docs" / "README.md"
    listed = {(index.parent / t.partition("#")[0]).resolve() for _, t in relative_links(index)}
    missing = [p.name for p in (REPO / "docs").glob("*.md") if p != index and p.resolve() not in listed]
    assert not missing, f"docs/README.md does not link {missing}"


@pytest.mark.parametrize("page", ["README.md", "docs/dsl.md"])
def test_the_quoted_objective_is_the_file(page):
    """The example that says "This is objectives/m1.py" is that file as it is (without its docstring)."""
    text = (REPO / page).read_text()
    after = text[text.index("objectives/m1.py"):]
    block = after[after.index("```python\n") + len("```python\n"):]
    block = block[:block.index("```")]
    source = (REPO / "objectives" / "m1.py").read_text()
    body = source[source.index('"""', 3) + 3:].lstrip("\n")
    assert block == body


@pytest.mark.parametrize("heading, expected", [
    ("The paper's nine scenarios", "the-papers-nine-scenarios"),
    ("The objectives in `objectives/`", "the-objectives-in-objectives"),
    ("A correction, said plainly", "a-correction-said-plainly"),
    ("What drives it", "what-drives-it"),
    ("From Python: `cbfgen.compile` & co", "from-python-cbfgencompile--co"),
    ("Set-up_2", "set-up_2"),
    ("The aggressive-behaviour case study", "the-aggressive-behaviour-case-study"),
    ("[Linked](x.md) heading", "linked-heading"),
])
def test_slug_follows_github(heading, expected):
    assert slug(heading) == expected


# -- tables ------------------------------------------------------------------------------------
TABLE_PAGES = [REPO / "BENCHMARKS.md", *PAGES]
DELIMITER = re.compile(r"^\|?\s*:?-+:?\s*(\|\s*:?-+:?\s*)*\|?$")
CELL_SEPARATOR = re.compile(r"(?<!\\)\|")  # GitHub splits cells even inside code unless escaped


def is_delimiter(row: str) -> bool:
    """A table's delimiter row; without a ``|`` it is a rule (``---``) or a heading's underline."""
    return "|" in row and bool(DELIMITER.match(row.strip()))


def cells(row: str) -> int:
    """The number of cells of a table row written with a leading and a trailing ``|``."""
    return len(CELL_SEPARATOR.split(row.strip()[1:-1]))


def tables(text: str) -> list[tuple[int, list[str]]]:
    """Every table outside code: (line number of its first row, its rows). A table is a run of
    non-blank lines of which one starts with ``|`` or is a delimiter row (``|---|:--:|``)."""
    found, block, fenced = [], [], False
    for number, line in enumerate([*text.splitlines(), ""], start=1):
        if FENCE.match(line.lstrip()):
            fenced = not fenced
        if fenced or FENCE.match(line.lstrip()) or not line.strip():
            if any(row.lstrip().startswith("|") or is_delimiter(row) for row in block):
                found.append((number - len(block), block))
            block = []
        else:
            block.append(line)
    return found


def table_problems(text: str) -> list[str]:
    """What is wrong with each table: a header row, then a delimiter row of as many cells, then
    body rows of as many cells, every row between a leading and a trailing ``|``."""
    problems = []
    for first, rows in tables(text):
        where = f"the table at line {first}"
        if any(not (r.strip().startswith("|") and r.strip().endswith("|")) for r in rows):
            problems.append(f"{where}: a row does not start and end with |")
            continue
        if len(rows) < 2 or is_delimiter(rows[0]) or not is_delimiter(rows[1]):
            problems.append(f"{where}: it needs a header row and then a delimiter row")
            continue
        width = cells(rows[0])
        for offset, row in enumerate(rows[1:], start=1):
            if offset > 1 and is_delimiter(row):
                problems.append(f"{where}: a second delimiter row at line {first + offset}")
            elif cells(row) != width:
                problems.append(f"{where}: line {first + offset} has {cells(row)} cells, the header {width}")
    return problems


@pytest.mark.parametrize("page", TABLE_PAGES, ids=lambda p: p.name)
def test_every_table_is_well_formed(page):
    assert table_problems(page.read_text()) == []


def test_the_pages_have_tables():
    assert len(tables((REPO / "BENCHMARKS.md").read_text())) >= 10


@pytest.mark.parametrize("text, problem", [
    ("| a | b |\n|---|--:|\n| 1 | 2 |\n", None),
    ("| a | `x \\| y` |\n|---|---|\n| 1 | 2 |\n", None),  # an escaped pipe is not a separator
    ("```\n| not | a table\n```\n", None),  # inside code
    ("Text.\n\n---\n\nHeading\n-------\n", None),  # a rule and a heading's underline
    ("| a | b |\n|---|---|\n| 1 | 2 | 3 |\n", "line 3 has 3 cells, the header 2"),
    ("| a | b |\n|---|---|---|\n| 1 | 2 |\n", "line 2 has 3 cells, the header 2"),
    ("| a | b |\n| 1 | 2 |\n", "header row and then a delimiter row"),
    ("Text.\n\n---------|---:|\n| x | 1 |\n", "does not start and end with |"),  # the stray fragment
    ("|---|---|\n| 1 | 2 |\n", "header row and then a delimiter row"),
    ("| a | b |\n|---|---|\n| 1 | 2 |\n|---|---|\n", "a second delimiter row at line 4"),
    ("| a | `x | y` |\n|---|---|\n", "line 2 has 2 cells, the header 3"),  # GitHub splits in code
])
def test_table_check_finds_each_problem(text, problem):
    problems = table_problems(text)
    if problem is None:
        assert problems == []
    else:
        assert len(problems) == 1 and problem in problems[0], problems
