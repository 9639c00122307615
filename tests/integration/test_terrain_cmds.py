"""`hopper fit-terrain` and `hopper hertz` from the command line: outputs, exit codes, and one
line naming the file, column and value for a bad data file (no traceback)."""
import os
import subprocess
import sys

import pytest
import tomllib

from orchestrator.app.cli import main
from orchestrator.studies import terrain_fit as tf
from terrain_fmu.params import TerrainParams

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def contact_csv(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("fit") / "data.csv")
    truth = TerrainParams(k_g=1.5e5, c_a=0.15, n=1.4, model=1)
    tf.write_contact_csv(path, tf.synthetic_contact_data(truth, drops=((0.0, 0.04),) * 2, force_noise=1.0, seed=3))
    return path


def test_fit_writes_a_terrain_block_and_a_plot(contact_csv, tmp_path, capsys):
    out = str(tmp_path / "fit.toml")
    assert main(["fit-terrain", contact_csv, "--model", "1", "--out", out]) == 0
    block = tomllib.load(open(out, "rb"))["terrain"]
    assert block["model"] == 1 and block["k_g"] == pytest.approx(1.5e5, rel=0.05)
    assert os.path.getsize(str(tmp_path / "fit.png")) > 10_000
    captured = capsys.readouterr()
    assert "[terrain]" in captured.out and "wrote" in captured.err


def test_fit_all_models_writes_the_comparison_plot(contact_csv, tmp_path):
    plot = str(tmp_path / "p.png")
    assert main(["fit-terrain", contact_csv, "--model", "all", "--fix", "beta=1", "--plot", plot]) == 0
    assert os.path.exists(str(tmp_path / "p_models.png"))


def write(tmp_path, text):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return str(path)


GOOD_ROW = "0.0,0.01,-1.0,0.0\n"


@pytest.mark.parametrize("text,needle", [
    ("t,foot_y,foot_vy\n" + "0,0,0\n" * 30, "missing column 'F_g'"),
    ("t,foot_y,foot_vy,F_g\n" + "".join("%g,0.01,-1,%s\n" % (k * 1e-4, "nan" if k == 7 else "0")
                                        for k in range(30)), "column 'F_g' row 9: value 'nan' is not finite"),
    ("t,foot_y,foot_vy,F_g\n" + "".join("%g,0.01,-1,%s\n" % (k * 1e-4, "x1" if k == 3 else "0")
                                        for k in range(30)), "column 'F_g' row 5: value 'x1' is not a number"),
    ("t,foot_y,foot_vy,F_g\n" + GOOD_ROW * 5, "5 data rows, a fit needs at least 20"),
    ("t,foot_y,foot_vy,F_g\n" + "".join("%g,0.01,-1,0\n" % (1.0 if k == 4 else k * 1e-4) for k in range(30)),
     "column 't' row 7"),
    ("", "empty file"),
    ("t,y,t\n1,2,3\n", "column 't' appears twice"),
])
def test_bad_files_give_one_line_and_exit_code_2(tmp_path, capsys, text, needle):
    path = write(tmp_path, text)
    assert main(["fit-terrain", path]) == 2
    err = capsys.readouterr().err
    assert needle in err and path in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_missing_file_and_bad_fix_are_exit_code_2(tmp_path, capsys):
    assert main(["fit-terrain", str(tmp_path / "none.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["fit-terrain", str(tmp_path / "none.csv"), "--fix", "k=1"]) == 2
    assert "--fix 'k=1'" in capsys.readouterr().err


def test_unidentifiable_fit_is_refused_with_exit_code_3(tmp_path, capsys):
    path = str(tmp_path / "one.csv")
    tf.write_contact_csv(path, tf.synthetic_contact_data(TerrainParams(k_g=4e5, a=2.0), drops=((0.0, 0.05),),
                                                         force_noise=1.0, seed=1))
    assert main(["fit-terrain", path]) == 3
    err = capsys.readouterr().err
    assert "single impact cannot separate a from beta" in err and err.count("\n") == 1


def test_drop_form_without_mass_is_refused(tmp_path, capsys):
    path = str(tmp_path / "drop.csv")
    tf.write_drop_csv(path, tf.synthetic_drop_data(TerrainParams(k_g=4e5, model=1), height=0.05, t_end=0.3,
                                                   dt=5e-4))
    assert main(["fit-terrain", path, "--model", "1"]) == 3
    assert "--mass" in capsys.readouterr().err


def test_hertz_command(capsys):
    assert main(["hertz", "--radius", "0.02"]) == 0
    out = capsys.readouterr().out
    assert "k_g = 4/3 E* sqrt(R) = 1.25551e+07 N/m^1.5" in out       # 4/3 * 50e6/0.75 * sqrt(0.02), granite ~rigid
    assert main(["hertz", "--paper"]) == 0
    assert "not reproducible" in capsys.readouterr().out
    assert main(["hertz", "--nu-foot", "0.6"]) == 2
    assert "nu_foot = 0.6" in capsys.readouterr().err


def test_help_texts_explain_the_forms():
    out = subprocess.run([sys.executable, "-m", "orchestrator.app.cli", "fit-terrain", "--help"], cwd=ROOT,
                         capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT)).stdout
    assert "foot_vy" in out and "Drop-test form" in out and "--bootstrap" in out
