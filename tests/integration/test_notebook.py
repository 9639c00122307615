"""examples/tutorial.ipynb executed as a reader would run it (nbclient, a fresh ipykernel),
in a temporary working folder: every cell runs, the figures and the results land under that
folder's results/, and nothing in the repository is written."""
import os
import re
from pathlib import Path

import nbformat
from nbclient import NotebookClient

from orchestrator.packaging import build

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "examples" / "tutorial.ipynb"


def tree(root: Path) -> dict:
    """Every file under root but .git, with its size and modification time."""
    out = {}
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d != ".git"]
        for name in files:
            st = os.stat(os.path.join(folder, name))
            out[os.path.relpath(os.path.join(folder, name), root)] = (st.st_size, st.st_mtime_ns)
    return out


def outputs(cell, kind="text/plain") -> str:
    return "".join(o.get("data", {}).get(kind, "") if "data" in o else o.get("text", "") for o in cell.outputs)


def test_the_tutorial_notebook_runs_in_a_temporary_folder(tmp_path, monkeypatch):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), "the notebook is stored without outputs"
    headings = [c.source.splitlines()[0] for c in nb.cells if c.cell_type == "markdown"]
    assert [h for h in headings if h.startswith("## ")] == [
        "## 1. The terrain alone (Fig. 4)", "## 2. A run", "## 3. A parameter change", "## 4. A small sweep",
        "## 5. An animation"]

    build.ensure_built()   # the FMUs are the build cache's business, not the notebook's
    before = tree(ROOT)
    nb.cells.append(nbformat.v4.new_code_cell("import orchestrator; print(orchestrator.__file__)"))
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    nbformat.write(nb, tmp_path / "executed.ipynb")
    assert tree(ROOT) == before, "the notebook wrote into the repository"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert outputs(code[-1]).strip() == str(ROOT / "orchestrator" / "__init__.py"), "this checkout's code ran"

    def cell(fragment):
        return next(c for c in code if fragment in c.source)

    residuals = [float(v) for v in re.findall(r"^\d+\s+(\S+)$", outputs(cell("t.E_damping + t.E_plastic")), re.M)]
    assert len(residuals) == 3 and max(abs(r) for r in residuals) < 1e-6      # J, energy balance of each drop
    assert re.findall(r"^(mp|xmp)\s+t_end\s+2\.0\s", outputs(cell("res.outcome")), re.M) == ["mp", "xmp"]
    sweep_table = outputs(cell("hopper.sweep("))
    assert len(re.findall(r"^\d\s+(?:80000|400000)\.0\s+[13]\.0\s+(?:settled|not_settled)\s+12\s", sweep_table,
                          re.M)) == 4
    for fragment, kind in (("drops.plot(", "image/png"), ("res.plot(", "image/png"), ("foot.png", "image/png"),
                           ("sw.plot()", "image/png"), ("animate(", "image/gif")):
        assert any(kind in o.get("data", {}) for o in cell(fragment).outputs), fragment

    out = tmp_path / "results" / "tutorial"
    for rel in ("fig4.png", "fig7_short/hops.csv", "fig7_short/xmp.csv", "xmp_soft/xmp.gif", "foot.png",
                "sweep/runs.parquet", "sweep/sweep.png"):
        assert (out / rel).stat().st_size > 0, rel
    assert sorted(os.listdir(tmp_path)) == ["executed.ipynb", "results"]
