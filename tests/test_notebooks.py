"""Each notebook runs top to bottom in quick mode (JAXBRACH_QUICK=1), so none of them rots."""

import importlib.util
import os

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
NOTEBOOKS = os.path.join(os.path.dirname(HERE), "notebooks")
_spec = importlib.util.spec_from_file_location("execute_notebooks", os.path.join(NOTEBOOKS, "execute.py"))
execute_notebooks = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(execute_notebooks)


@pytest.mark.slow
@pytest.mark.parametrize("name", execute_notebooks.NOTEBOOKS)
def test_notebook_runs_in_quick_mode(name, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXBRACH_QUICK", "1")
    out = tmp_path / name
    execute_notebooks.execute(os.path.join(NOTEBOOKS, name), str(out))
    import nbformat

    nb = nbformat.read(str(out), as_version=4)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    # every code cell ran (an execution count each)
    assert all(c.get("execution_count") for c in nb.cells if c.cell_type == "code")


def test_committed_notebooks_carry_outputs():
    import nbformat

    for name in execute_notebooks.NOTEBOOKS:
        nb = nbformat.read(os.path.join(NOTEBOOKS, name), as_version=4)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code and all(c.get("outputs") or not c.source.strip() for c in code[1:]), name
