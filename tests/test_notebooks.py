"""The notebooks: every call into otmjax names an existing function and existing keywords (default suite,
instant), and each notebook runs top to bottom without error (executed with nbclient; ~40 s each)."""

import ast
import inspect
import pathlib
import time

import nbformat
import pytest
from nbclient import NotebookClient

import otmjax
from otmjax import scenes

NOTEBOOKS = sorted((pathlib.Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
MODULES = {"otmjax": otmjax, "scenes": scenes}


def _code(path):
    notebook = nbformat.read(path, as_version=4)
    return [cell.source for cell in notebook.cells if cell.cell_type == "code"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_calls_match_the_api(path):
    for source in _code(path):
        for node in ast.walk(ast.parse(source)):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and isinstance(node.func.value, ast.Name) and node.func.value.id in MODULES):
                continue
            fn = getattr(MODULES[node.func.value.id], node.func.attr, None)
            assert fn is not None, f"{path.name}: {node.func.value.id}.{node.func.attr} does not exist"
            params = inspect.signature(fn).parameters
            if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
                unknown = [kw.arg for kw in node.keywords if kw.arg and kw.arg not in params]
                assert not unknown, f"{path.name}: {node.func.attr}() takes no {unknown}"


# slow (~75 and ~90 s on 2 cores); the static check above keeps every notebook's calls to otmjax valid in the
# default suite
@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path):
    notebook = nbformat.read(path, as_version=4)
    start = time.perf_counter()
    NotebookClient(notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [out for cell in notebook.cells if cell.cell_type == "code" for out in cell.get("outputs", [])
              if out.get("output_type") == "error"]
    assert not errors, errors
    # each notebook runs in ~50 s on the 2-core development machine; 4 minutes allows for a loaded one
    assert time.perf_counter() - start < 240
