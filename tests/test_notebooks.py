"""Every notebook runs top to bottom (quick mode: `SEAJAX_QUICK=1`)."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

pytestmark = pytest.mark.slow  # the full suite runs these; the fast tier skips them

# Run last: the notebooks whose programs `test_cli.py`'s commands compile too (the quick
# reproduction and `seajax tune`, about 20 s and 6 s of compilation at the suite's level),
# which by then the other xdist worker has run (tests/conftest.py, LONGEST_FIRST), so
# that they load those programs from the suite's shared cache instead of compiling them
# at the same time as the command.
_LAST = ("01_paper_reproduced", "06_identified_pipeline")
NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"),
                   key=lambda p: (p.stem in _LAST, p.stem))


def test_there_are_notebooks():
    names = [p.stem for p in NOTEBOOKS]
    assert len(names) >= 4, names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, monkeypatch, tmp_path):
    monkeypatch.setenv("SEAJAX_QUICK", "1")
    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the notebooks' exports: nothing left behind
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    assert any(c.cell_type == "code" and c.get("outputs") for c in nb.cells), (
        f"{path.name} is committed without outputs"
    )
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    assert os.environ["SEAJAX_QUICK"] == "1"
