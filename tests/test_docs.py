"""The docs are self-contained: every reference resolves inside the repository, the paper's
decisions are written once in the report's table and once in docs/paper_notes.md, and the
code speaks of the project alone."""

import re
from pathlib import Path

import pytest

from seajax._report.deviations import DEVIATIONS

ROOT = Path(__file__).resolve().parents[1]
TEXT_FILES = sorted(
    [*ROOT.glob("seajax/**/*.py"), *ROOT.glob("tests/*.py"), *ROOT.glob("benchmarks/*.py"),
     *ROOT.glob("notebooks/*.py"), *ROOT.glob("notebooks/*.ipynb"), *ROOT.glob("docs/*.md"),
     ROOT / "README.md", ROOT / "DESIGN.md"]
)


def test_every_deviation_has_its_section_in_paper_notes():
    notes = (ROOT / "docs" / "paper_notes.md").read_text()
    headings = dict(re.findall(r"^### (\d+)\. (.+)$", notes, flags=re.M))
    assert sorted(int(k) for k in headings) == list(range(1, 17))
    for item, topic, _decision, _where in DEVIATIONS:
        assert headings[str(item)] == topic, (item, topic, headings[str(item)])


@pytest.mark.parametrize("path", TEXT_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_reference_outside_the_repository(path):
    text = path.read_text()
    if path.name == "test_docs.py":
        return
    bad = [
        (r"\bNOTES item", "cite docs/paper_notes.md"),
        (r"\bNOTES\.md\b", "cite docs/paper_notes.md"),
        (r"shared/|bench/PSO_LQR_TASK|(?<![\w/])PSO_LQR_TASK\.md", "cite docs/pso_lqr_task.md"),
        (r"\b[Ii]ssues? \d+", "speak of the project, not its tracker"),
        (r"/work/|/home/|/root/", "no absolute paths of a machine"),
    ]
    for pattern, why in bad:
        m = re.search(pattern, text)
        assert m is None, f"{path.relative_to(ROOT)}: {m.group(0)!r} ({why})"


def test_markdown_links_resolve():
    for md in [*ROOT.glob("docs/*.md"), ROOT / "README.md", ROOT / "DESIGN.md"]:
        for target in re.findall(r"\]\(([^)#\s]+)", md.read_text()):
            if "://" in target:
                continue
            assert (md.parent / target).exists(), f"{md.name}: link {target} does not resolve"


NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
_PRIVATE = re.compile(r"\bseajax(?:\.\w+)*\._(?!_)\w+")  # `seajax.x._y`, not `__version__`


def _code_cells(path):
    import nbformat

    return [c.source for c in nbformat.read(path, as_version=4).cells if c.cell_type == "code"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebooks_use_public_names_only(path):
    private = [m.group(0) for src in _code_cells(path) for m in _PRIVATE.finditer(src)]
    assert not private, f"{path.name} uses private names: {private}"


def test_the_private_name_rule_bites():
    assert _PRIVATE.search("from seajax.ident._paper import paper_table6")
    assert _PRIVATE.search("seajax._design.safety.CONSTRAINTS")
    assert not _PRIVATE.search("print(seajax.__version__, seajax.ident.arx, seajax.CONSTRAINTS)")


def test_every_notebook_is_built_from_its_cell_sources():
    # notebooks/_build.py builds each notebook from notebooks/_cells.py: the two agree
    import sys

    import nbformat

    sys.path.insert(0, str(ROOT / "notebooks"))
    try:
        from _cells import NOTEBOOKS as SOURCES
    finally:
        sys.path.remove(str(ROOT / "notebooks"))
    assert sorted(SOURCES) == [p.stem for p in NOTEBOOKS]
    for path in NOTEBOOKS:
        cells = nbformat.read(path, as_version=4).cells
        want = [("md" if c.cell_type == "markdown" else "code", c.source) for c in cells]
        assert [(k, s.strip("\n")) for k, s in SOURCES[path.stem]] == want, path.name
