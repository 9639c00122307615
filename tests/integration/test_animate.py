"""`hopper animate`: frame count and timing of the GIF (and MP4), the craters it draws against
the terrain's law, and one-line errors for a user's mistakes."""
import math

import numpy as np
import pytest
from PIL import Image

from orchestrator.app import animate as an
from orchestrator.app import cli
from orchestrator.app import results as rs


def test_gif_has_one_frame_every_speed_over_fps_seconds(viz_results, tmp_path, capsys):
    out = tmp_path / "a.gif"
    # 0.4 s of run at half speed is 0.8 s of video: 8 intervals of 0.1 s at 10 fps, 9 frames
    assert cli.main(["animate", str(viz_results), "--run", "xmp", "--from", "0.2", "--to", "0.6",
                     "--speed", "0.5", "--fps", "10", "-o", str(out)]) == 0
    assert "9 frames" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.n_frames == 9
        assert im.size == (800, 520)
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
    assert durations == [100] * 9


def test_default_window_is_the_whole_run_at_real_time(viz_results, tmp_path):
    run = rs.load(str(viz_results), ["mp"])[0]      # mp stopped early at its 7th hop
    out = tmp_path / "mp.gif"
    assert cli.main(["animate", str(viz_results), "--run", "mp", "--fps", "5", "-o", str(out)]) == 0
    with Image.open(out) as im:
        assert im.n_frames == math.floor(run.t[-1] * 5 + 1e-9) + 1


def test_frame_png_is_written(viz_results, tmp_path):
    png = tmp_path / "f.png"
    assert cli.main(["animate", str(viz_results), "--from", "1.0", "--to", "1.1", "-o", str(tmp_path / "a.gif"),
                     "--frame", "1.05", str(png)]) == 0
    with Image.open(png) as im:
        assert im.size == (800, 520)


def test_mp4_has_the_expected_frames(viz_results, tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "a.mp4"
    assert cli.main(["animate", str(viz_results), "--from", "0", "--to", "1.0", "--fps", "20", "-o", str(out)]) == 0
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert frames == 21


def test_craters_follow_the_force_law(viz_results):
    """No crater where max lambda = 1; on a = 1 ground the first impact instance at a spot
    (lambda_c = 1, lambda_r = 1 + a (1 - exp(-beta)), eq. 8) leaves
    y_e = y_max (1 - (lambda_c / lambda_r)^(1/n)) (the exact rule of eq. 10)."""
    run = rs.load(str(viz_results), ["xmp"])[0]
    c = an.contacts(run)
    yf = run.col("robot.foot_y")
    index = run.col("terrain.impact_index")
    lam_r = 1.0 + 1.0 * (1.0 - math.exp(-1.0))
    soft = 0
    for a, b, x, depth in zip(c.i0, c.i1, c.x, c.after):
        y_max = -yf[a:b + 1].min()
        if x < 0.3:
            assert depth == 0.0
        elif index[b] == 1:      # one instance: no recompression in this contact
            soft += 1
            assert depth == pytest.approx(y_max * (1.0 - (1.0 / lam_r) ** (1.0 / 1.5)), rel=0.01)
    assert soft >= 3


def test_regions_come_from_the_scenario_profile(viz_results):
    run = rs.load(str(viz_results), ["xmp"])[0]
    assert [(r.x0, r.x1, r.k_g, r.a) for r in run.regions] == [(-math.inf, 0.3, 4e5, 0.0), (0.3, math.inf, 8e4, 1.0)]
    assert [r.label for r in run.regions] == ["k_g = 4e5, max λ = 1", "k_g = 8e4, max λ = 2"]


def test_frame_times():
    assert np.allclose(an.frame_times(1.0, 2.0, 0.5, 10), 1.0 + 0.05 * np.arange(21))
    assert len(an.frame_times(0.0, 16.0, 1.0, 25)) == 401


@pytest.mark.parametrize("args, words", [
    (["--run", "nope"], ["--run 'nope'", "xmp, mp"]),
    (["--from", "1.0", "--to", "0.5"], ["--from 1 --to 0.5", "empty"]),
    (["--to", "99"], ["--to 99", "outside run"]),
    (["--speed", "-1"], ["--speed -1"]),
    (["--fps", "0"], ["--fps 0"]),
    (["-o", "x.avi"], ["unknown format", ".avi"]),
])
def test_user_mistakes_are_one_line_and_exit_2(viz_results, capsys, args, words):
    assert cli.main(["animate", str(viz_results)] + args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "Traceback" not in err
    for w in words:
        assert w in err


def test_missing_folder(tmp_path, capsys):
    assert cli.main(["animate", str(tmp_path / "none")]) == 2
    assert "no such directory" in capsys.readouterr().err
