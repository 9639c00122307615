"""The terrain FMU outside our master: fmpy's own simulate_fmu (the example script) and the
non-Python C++ engine ecos with libpython preloaded, as the README shows."""
import csv
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from orchestrator.packaging import build

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def terrain_fmu(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    return build.build_fmu(build.SPECS[0], out)


def import_example(name):
    import importlib
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.pop(0)


def test_example_drives_the_terrain_fmu_alone(terrain_fmu, tmp_path):
    terrain_alone = import_example("terrain_alone")
    png = tmp_path / "t.png"
    result = terrain_alone.main([str(terrain_fmu), "--out", str(png)])
    assert png.stat().st_size > 10_000
    assert result["impact_index"].max() == 2, "the second press reuses the contact point"
    assert result["surface_y"][-1] < 0 and result["E_plastic"][-1] > 0
    assert (result["F_g"] >= 0).all()


def test_terrain_fmu_runs_under_ecos(terrain_fmu, tmp_path):
    from conftest import require_ecos
    require_ecos()
    import ecospy
    exe = Path(ecospy.__file__).parent / "binaries" / "ecos"
    os.chmod(exe, 0o755)
    lib = os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY"))
    env = dict(os.environ, LD_PRELOAD=lib)
    res = subprocess.run([str(exe), "simulate", "--path", str(terrain_fmu), "--stepSize", "1e-3", "--stopTime", "0.05"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = list(csv.reader(open(tmp_path / "terrain.csv")))
    header = [h.strip() for h in rows[0]]
    assert any("F_g" in h for h in header)
    assert len(rows) > 40


@pytest.mark.slow
def test_example_puts_the_terrain_under_a_user_ball_fmu_through_an_ssp(terrain_fmu, tmp_path):
    ball_on_terrain_ssp = import_example("ball_on_terrain_ssp")
    png = tmp_path / "ball.png"
    res = ball_on_terrain_ssp.main(["--terrain", str(terrain_fmu), "--out", str(png)])
    assert png.stat().st_size > 10_000
    F = res["terrain.F_g"]
    assert (F >= 0).all() and F.max() > 100.0
    # Hunt-Crossley (a = 0): the ball leaves the ground again and rises
    assert res["ball.foot_y"][-1] > 0.0 and res["ball.foot_vy"][F.argmax():].max() > 0.5
