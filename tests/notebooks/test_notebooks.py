"""Execute every step-through notebook in ``notebooks/`` top to bottom; any cell error fails the test.

The notebooks are committed with their outputs (``make notebooks`` re-executes them in place); the
execution test clears those first, so it checks the code, not the saved outputs.

The kernel is the interpreter running the tests: a throw-away ``python3`` kernelspec pointing at
``sys.executable`` is put first on ``JUPYTER_PATH``, so a fresh CI virtual environment needs no
``ipykernel install``. Each notebook runs in its own temporary working directory.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"
# notebooks that need more than about a minute on two busy cores run with -m slow
SLOW = {"02_semantic_gaussian_map.ipynb", "03_change_detection.ipynb"}
CELL_TIMEOUT_S = 600


def _params():
    out = []
    for p in sorted(NOTEBOOKS.glob("*.ipynb")):
        marks = [pytest.mark.slow] if p.name in SLOW else []
        out.append(pytest.param(p, id=p.stem, marks=marks))
    return out


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory, monkeypatch_module):
    """A ``python3`` kernelspec running this interpreter, first on JUPYTER_PATH."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (tests)", "language": "python"}))
    monkeypatch_module.setenv("JUPYTER_PATH", str(root))
    from jupyter_client.kernelspec import KernelSpecManager

    resolved = KernelSpecManager().get_kernel_spec("python3")
    assert resolved.argv[0] == sys.executable, f"python3 kernel resolves to {resolved.argv}, not {sys.executable}"
    return root


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


@pytest.mark.parametrize("path", [pytest.param(p, id=p.stem) for p in sorted(NOTEBOOKS.glob("*.ipynb"))])
def test_notebooks_committed_with_outputs_and_figures(path: Path):
    """A reader on a code host sees every notebook executed top to bottom (``make notebooks``), figures included."""
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1)), \
        f"{path.name}: not executed top to bottom in one run; run `make notebooks`"
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"], f"{path.name} is committed with an error"
    assert any("image/png" in o.get("data", {}) for o in outputs), f"{path.name} has no figure output"
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "\r" not in text and "\x1b[" not in text, f"{path.name}: progress-bar residue in the outputs"


def test_notebooks_exist():
    names = [p.name for p in NOTEBOOKS.glob("*.ipynb")]
    assert "01_simulator_and_relocation.ipynb" in names, f"notebooks found: {names}"


@pytest.mark.parametrize("path", _params())
def test_notebook_runs(path: Path, kernel_env, tmp_path):
    nb = nbformat.read(path, as_version=4)
    for c in nb.cells:  # run the code afresh, not the committed outputs
        if c.cell_type == "code":
            c.outputs, c.execution_count = [], None
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=CELL_TIMEOUT_S,
                                     resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()
    except nbclient.exceptions.CellExecutionError as e:  # the message names the cell and the traceback
        pytest.fail(f"{path.name} failed:\n{e}")
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors, f"{path.name}: {errors[0]['ename']}: {errors[0]['evalue']}"
