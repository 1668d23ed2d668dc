"""README.md is a map and docs/ the per-command reference (issue 26): the links hold.

Known answers: every relative link ``[..](path[#anchor])`` in README.md, docs/*.md, benchmarks/RESULTS.md
and experiments/*/README.md names a file or folder of the repository, and an anchor names a heading
of that markdown file (GitHub's rule); every command of ``gsj.cli.COMMANDS`` has one row in the
README's command table linking to an existing docs/<name>.md; the README stays a map (<= 300 lines);
docs/errors.md ends with the heading the error classes are added under.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _docs() -> list[Path]:
    return sorted([REPO / "README.md", REPO / "benchmarks" / "RESULTS.md", *(REPO / "docs").glob("*.md"),
                   *(REPO / "experiments").glob("*/README.md")])


def _prose(text: str) -> str:
    """The text outside fenced code blocks (a link-like string in a code block is not a link)."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not fenced:
            out.append(re.sub(r"`[^`]*`", "", line))   # nor is one inside a code span
    return "\n".join(out)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces -> '-'."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    fenced = False
    for line in path.read_text().splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"#{1,6} (.*)", line)
        if m:
            s = slug(m.group(1))
            n = seen.get(s, 0)
            seen[s] = n + 1
            out.add(s if n == 0 else f"{s}-{n}")
    return out


def broken_links(path: Path) -> list[str]:
    bad = []
    for target in LINK.findall(_prose(path.read_text())):
        if re.match(r"[a-z]+:", target):          # http(s):, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            bad.append(f"{path.relative_to(REPO)}: {target} (no such path)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{path.relative_to(REPO)}: {target} (no heading with that anchor)")
    return bad


def test_slug_known_answers():
    assert slug("Data layout") == "data-layout"
    assert slug("What `make demo` prints") == "what-make-demo-prints"
    assert slug("From docs/world-labels.md") == "from-docsworld-labelsmd"
    assert slug("gsj — grasp supervision in JAX") == "gsj--grasp-supervision-in-jax"


def test_checker_finds_a_broken_link_and_anchor(tmp_path):
    (tmp_path / "a.md").write_text("# Top\n\n[ok](b.md#part) [gone](nope.md) [bad](b.md#nothing) "
                                   "[self](#top) `[code](x.md)`\n```\n[fenced](y.md)\n```\n")
    (tmp_path / "b.md").write_text("## Part\n")
    global REPO
    old, REPO = REPO, tmp_path
    try:
        assert broken_links(tmp_path / "a.md") == ["a.md: nope.md (no such path)",
                                                   "a.md: b.md#nothing (no heading with that anchor)"]
    finally:
        REPO = old


@pytest.mark.parametrize("path", _docs(), ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(path):
    assert broken_links(path) == []


def test_every_command_has_a_row_linking_its_reference():
    from gsj.cli import COMMANDS

    text = (REPO / "README.md").read_text()
    rows = {m.group(1): m.group(2) for m in
            re.finditer(r"^\| `gsj ([a-z0-9-]+)` \|[^\n]*\[docs/[^\]]*\]\((docs/[^)]+\.md)\) \|$", text, re.M)}
    assert sorted(rows) == sorted(COMMANDS)
    for name, doc in rows.items():
        assert (REPO / doc).is_file(), (name, doc)
        assert f"gsj {name}" in (REPO / doc).read_text(), (name, doc)   # the page documents it


def test_readme_is_a_map_and_errors_page_has_its_heading():
    readme = (REPO / "README.md").read_text()
    assert readme.count("\n") <= 300
    assert "<!-- bench-table:begin -->" not in readme      # the bench table lives in RESULTS.md only
    assert readme.count("<!-- demo -->") == 1 and readme.count("<!-- demo:end -->") == 1
    errors = (REPO / "docs" / "errors.md").read_text()
    guarded = errors.split("## Guarded classes of bad input", 1)[1]
    rows = [line.split("|")[1].strip(" *") for line in guarded.splitlines() if line.startswith("| **")]
    # issue 25's classes, each with a row
    assert set(rows) >= {"Data loss, exit 0", "A failed run blocks its own fix", "Tracebacks", "No upper bounds",
                         "Timeouts not honoured", "Garbage accepted silently", "Leftovers"}
