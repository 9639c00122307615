"""Every case of benchmarks/faults.py as a test: signals sent to the CLI process (one run,
parallel runs, a sweep; SIGKILL then resume), a full and a read-only disk, damaged and rebuilt
FMUs, edited checkpoints, two runs into one folder, bad paths and counts, and FMU instances
created and freed many times in one process (500 cycles here, 10000 in the benchmark).

Each case checks its own promise (exit code, files kept byte for byte or as far as the run
got, the one-line message, no child process left) and returns a row; a row that is not as
promised fails with what happened. The full-disk case mounts a tmpfs when run as root and
otherwise makes the atomic writer fail with ENOSPC in-process."""
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("faults", ROOT / "benchmarks" / "faults.py")
faults = importlib.util.module_from_spec(_spec)
sys.modules["faults"] = faults   # its dataclasses look their module up
_spec.loader.exec_module(faults)

CASES = faults.CASES + [faults.memory_case(500)]


@pytest.mark.parametrize("fn", CASES, ids=[fn.__name__ for fn in CASES])
def test_fault_case(fn, tmp_path):
    row = faults.run_case(fn, tmp_path)
    assert row.ok, "%s: %s | lost: %s | message: %s | exit %s | %s" % (row.case, row.outcome, row.lost, row.message,
                                                                       row.code, row.detail)
    assert row.lost == "nothing"

