"""The documentation: the README's snippets run, its links and the docs' resolve, its command
table is the CLI's, its results block is the published report's, and the code cites only
documents that exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from experiments.cli import build_parser
from experiments.report import readme_block

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = sorted((REPO / "docs").rglob("*.md"))
LINK = re.compile(r"!?\[[^\]]*\]\(([^()\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading."""
    text = re.sub(r"[`*_]", lambda m: "_" if m.group(0) == "_" else "", heading.strip().lower())
    return re.sub(r"\s", "-", re.sub(r"[^\w\s-]", "", text))


def _anchors(path: Path) -> set[str]:
    return {_slug(line.lstrip("#")) for line in path.read_text().splitlines()
            if line.startswith("#")}


def test_the_readme_is_a_users_document():
    assert len(README.read_text().splitlines()) <= 300


@pytest.mark.parametrize("doc", [README, *DOCS], ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(doc: Path):
    text = re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)  # links in code are code
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):  # http(s), mailto: not ours to check
            continue
        path, _, anchor = target.partition("#")
        resolved = (doc.parent / path).resolve() if path else doc
        assert resolved.exists(), f"{doc.relative_to(REPO)}: {target} does not exist"
        if anchor and resolved.suffix == ".md":
            assert anchor in _anchors(resolved), f"{doc.relative_to(REPO)}: no #{anchor}"


def test_the_command_table_is_the_cli():
    """Every ``t42`` command has a row, and every row's command exists."""
    table = README.read_text().split("## Commands", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"^\| `t42 ([a-z-]+)", table, flags=re.M))
    parser = build_parser()
    commands = set(parser._subparsers._group_actions[0].choices)
    assert named == commands


def test_the_results_block_is_the_published_summary():
    """Between its markers the README holds exactly what ``t42 report --publish`` wrote."""
    summary = REPO / "docs" / "results" / "summary.md"
    assert summary.is_file(), "run `t42 report --publish`"
    assert readme_block(README) == summary.read_text().strip()


def test_the_code_cites_only_documents_in_the_repository():
    """No docstring or comment points at a document that is not here (the project once cited
    a "DESIGN §" that was not)."""
    cited = re.compile(r"(?<![\w/.])((?:docs|hardware)/[\w./-]+\.(?:md|json|png|yaml))")
    sources = [p for d in ("t42_env", "agents", "hardware", "experiments", "benchmarks",
                           "tests", "scripts") for p in (REPO / d).rglob("*")
               if p.suffix in (".py", ".yml", ".sh")]
    missing = {f"{p.relative_to(REPO)}: {m}" for p in sources
               for m in cited.findall(p.read_text()) if not (REPO / m).exists()}
    assert not missing
    assert not [p for p in sources if "DESIGN §" in p.read_text() and p.name != "test_docs.py"]


def _snippets() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


@pytest.mark.slow
def test_every_readme_snippet_runs_in_order():
    """The README's Python blocks, in order, in one namespace (a later block uses what an
    earlier one made), as a user would paste them."""
    blocks = _snippets()
    assert len(blocks) >= 4
    namespace: dict[str, object] = {}
    for k, code in enumerate(blocks):
        exec(compile(code, f"README.md, python block {k + 1}", "exec"), namespace)
    # What the blocks promise: a plan for a reachable task, the deployable planner's metrics.
    assert namespace["plan"] is not None and namespace["action"] is not None
    assert 0.0 <= namespace["metrics"].success_rate <= 1.0
