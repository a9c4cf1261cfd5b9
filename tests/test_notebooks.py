"""The notebooks' own harness: each jupytext pair is in sync and each committed .ipynb
was executed top to bottom, so that nbval compares against real outputs.

nbval itself (``--nbval`` in pyproject.toml) re-runs every ``notebooks/*.ipynb`` and
compares its outputs; a notebook with no stored outputs would pass nbval silently, which
is what the checks here rule out.
"""
from pathlib import Path

import jupytext
import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
SOURCES = sorted(NOTEBOOKS.glob("*.py"))


def _cells(notebook):
    return [(c.cell_type, c.source.strip()) for c in notebook.cells if c.source.strip()]


def test_there_are_notebooks():
    assert SOURCES, f"no percent-format notebooks in {NOTEBOOKS}"


@pytest.mark.parametrize("source", SOURCES, ids=lambda p: p.name)
def test_pair_in_sync(source):
    paired = source.with_suffix(".ipynb")
    assert paired.exists(), f"{source.name} has no paired {paired.name}: run `make notebooks`"
    from_py = jupytext.read(source)
    from_ipynb = nbformat.read(paired, as_version=4)
    assert _cells(from_py) == _cells(from_ipynb), (
        f"{source.name} and {paired.name} differ: run `make notebooks` and commit both")
    formats = from_py.metadata.get("jupytext", {}).get("formats", "")
    assert "ipynb" in formats and "py:percent" in formats, f"{source.name} is not paired as ipynb,py:percent"
    assert from_py.metadata.get("kernelspec", {}).get("name") == "python3", f"{source.name} names no python3 kernel"


@pytest.mark.parametrize("source", SOURCES, ids=lambda p: p.name)
def test_committed_outputs_are_from_one_full_run(source):
    notebook = nbformat.read(source.with_suffix(".ipynb"), as_version=4)
    code = [c for c in notebook.cells if c.cell_type == "code" and c.source.strip()]
    counts = [c.get("execution_count") for c in code]
    assert counts == list(range(1, len(code) + 1)), (
        f"{source.name}: cells were not executed once, top to bottom (execution counts {counts})")
    assert sum(len(c.outputs) for c in code) > 0, f"{source.name}: no outputs stored"
    errors = [o for c in code for o in c.outputs if o.get("output_type") == "error"]
    assert not errors, f"{source.name}: stored outputs contain an error"
