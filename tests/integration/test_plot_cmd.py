"""`hopper plot`: recorded variables, per-hop variables, unknown and ambiguous names."""
from PIL import Image

from orchestrator.app import cli


def test_plot_recorded_variables_one_panel_each(viz_results, tmp_path, capsys):
    one, three = tmp_path / "one.png", tmp_path / "three.png"
    assert cli.main(["plot", str(viz_results), "robot.y", "-o", str(one)]) == 0
    assert capsys.readouterr().out.strip() == str(one)
    # bare names: F_g is terrain.F_g; hops.apex_height one value per apex, at its time
    assert cli.main(["plot", str(viz_results), "robot.y", "F_g", "hops.apex_height", "--run", "xmp",
                     "-o", str(three)]) == 0
    with Image.open(one) as a, Image.open(three) as b:
        assert a.size[0] == b.size[0] and b.size[1] > 2 * a.size[1]


def test_plot_against_another_variable_and_per_hop(viz_results, tmp_path):
    assert cli.main(["plot", str(viz_results), "terrain.F_g", "--x", "robot.foot_y",
                     "-o", str(tmp_path / "a.png")]) == 0
    assert cli.main(["plot", str(viz_results), "hops.apex_height", "hops.tau_s", "-o", str(tmp_path / "b.png")]) == 0
    assert (tmp_path / "a.png").stat().st_size > 0 and (tmp_path / "b.png").stat().st_size > 0


def test_unknown_variable_is_listed_with_the_recorded_ones(viz_results, capsys):
    assert cli.main(["plot", str(viz_results), "robot.y", "nope", "--x", "neither"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "unknown variables nope, --x neither" in err
    assert "robot.y" in err and "terrain.F_g" in err and "hops.apex_height" in err


def test_ambiguous_and_mixed_names(viz_results, capsys):
    assert cli.main(["plot", str(viz_results), "phase"]) == 2
    assert "terrain.phase, controller.phase" in capsys.readouterr().err
    assert cli.main(["plot", str(viz_results), "robot.y", "--x", "hops.hop"]) == 2
    assert "per-hop --x hops.hop" in capsys.readouterr().err


def test_bad_folder_run_and_output(viz_results, tmp_path, capsys):
    assert cli.main(["plot", str(tmp_path / "none"), "robot.y"]) == 2
    assert "no such directory" in capsys.readouterr().err
    assert cli.main(["plot", str(viz_results), "robot.y", "--run", "zz"]) == 2
    assert "has runs xmp, mp" in capsys.readouterr().err
    assert cli.main(["plot", str(viz_results), "robot.y", "-o", str(tmp_path / "a.jpg")]) == 2
    assert ".png, .pdf or .svg" in capsys.readouterr().err
