"""The product docs stand alone: README.md and docs/ point to nothing outside the repository, and
every relative link in them resolves to a file in it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
#: what points outside a clone: parent directories, this machine's work tree, the design notes
OUTSIDE = re.compile(r"\.\./|\.\.\\|/work/|shared/spec|shared/reference|shared/seed|file://|~/")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def test_there_are_docs_and_the_readme_links_the_design_and_the_method() -> None:
    readme = (ROOT / "README.md").read_text()
    assert "(docs/architecture.md)" in readme and "(docs/method.md)" in readme
    assert {"architecture.md", "method.md"} <= {p.name for p in DOCS}


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_doc_points_outside_the_repository(doc: Path) -> None:
    bad = [f"line {i}: {m.group(0)!r} in {line.strip()[:80]!r}"
           for i, line in enumerate(doc.read_text().splitlines(), 1) for m in OUTSIDE.finditer(line)]
    assert not bad, f"{doc.name} points outside the repository:\n" + "\n".join(bad)


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(doc: Path) -> None:
    for target in LINK.findall(doc.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue  # a web address or an anchor on the same page
        path = (doc.parent / target.split("#")[0]).resolve()
        assert path.is_relative_to(ROOT) and path.exists(), f"{doc.name}: link {target!r} does not resolve"


def test_the_check_sees_an_outside_path() -> None:
    assert OUTSIDE.search("Design: `../shared/spec/architecture.md`")
    assert OUTSIDE.search("see /work/shared/reference/peers.md")
    assert not OUTSIDE.search("see docs/method.md and [scenes](scenes.md)")
