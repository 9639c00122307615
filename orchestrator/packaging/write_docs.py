"""`python -m orchestrator.packaging.write_docs [FMU_DIR] [--check]`: write docs/fmus.md from the
built FMUs (building those missing or stale first), or check that it is current."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import paths
from . import build, fmu_docs
from .archive import ArchiveError

ROOT = paths.SOURCE_ROOT
DOC_PATH = ROOT / "docs" / "fmus.md"


def generate(fmu_dir, log=None) -> str:
    """docs/fmus.md for the three FMUs in fmu_dir, building those missing or stale first."""
    fmu_dir = Path(fmu_dir)
    if fmu_dir.exists() and not fmu_dir.is_dir():
        raise fmu_docs.ModelDescriptionError("FMU_DIR %s is not a folder" % fmu_dir)
    paths = build.ensure_built(fmu_dir, log=log or (lambda msg: print(msg, file=sys.stderr)))
    return fmu_docs.markdown(fmu_docs.read_models(paths))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m orchestrator.packaging.write_docs",
                                     description="Write docs/fmus.md from the FMUs' modelDescription.xml.")
    parser.add_argument("fmu_dir", nargs="?", default=None, metavar="FMU_DIR",
                        help="folder of terrain.fmu, robot.fmu, controller.fmu (default: fmus/); stale or "
                             "missing FMUs are built first")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if docs/fmus.md is not current")
    args = parser.parse_args(argv)
    try:
        text = generate(args.fmu_dir or build.FMU_DIR)
    except (fmu_docs.ModelDescriptionError, ArchiveError, OSError) as exc:
        print("write_docs: %s" % exc, file=sys.stderr)
        return 2
    rel = DOC_PATH.relative_to(ROOT)
    if args.check:
        current = DOC_PATH.read_text(encoding="utf-8") if DOC_PATH.exists() else None
        if current != text:
            print("%s is %s: run python -m orchestrator.packaging.write_docs" % (rel, "missing" if current is None
                                                                     else "not current"), file=sys.stderr)
            return 1
        print("%s is current" % rel)
        return 0
    DOC_PATH.parent.mkdir(parents=True, exist_ok=True)
    DOC_PATH.write_text(text, encoding="utf-8")
    print("wrote %s" % rel)
    return 0


if __name__ == "__main__":
    sys.exit(main())
