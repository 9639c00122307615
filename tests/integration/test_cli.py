"""End to end: `hopper reference` writes the tables and plots the issue names."""
import csv
import os
import subprocess
import sys

import pytest

from orchestrator.app import cli
from orchestrator.reference.experiments import FIG4_COLUMNS, FIG5_COLUMNS


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_reference_fig4_writes_csv_and_png(tmp_path):
    assert cli.main(["reference", "fig4", "--out", str(tmp_path)]) == 0
    rows = read_csv(tmp_path / "fig4.csv")
    assert tuple(rows[0].keys()) == FIG4_COLUMNS
    assert [float(r["lambda_r"]) for r in rows] == [1.0, 1.5, 2.0, 3.0, 4.0]
    assert float(rows[0]["v_out"]) / float(rows[0]["v_in"]) == pytest.approx(0.583, abs=5e-4)
    assert os.path.getsize(tmp_path / "fig4.png") > 10_000


@pytest.mark.slow
def test_reference_fig5_through_the_console_script(tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "hopper")
    cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "orchestrator.app.cli"]
    out = subprocess.run(cmd + ["reference", "fig5", "--out", str(tmp_path)], capture_output=True, text=True,
                         check=True).stdout
    assert "fig5:" in out
    rows = read_csv(tmp_path / "fig5.csv")
    assert tuple(rows[0].keys()) == FIG5_COLUMNS
    assert [int(r["i"]) for r in rows] == list(range(1, len(rows) + 1))
    assert len(rows) >= 4
    assert os.path.getsize(tmp_path / "fig5.png") > 10_000
