"""The figures' helpers: bars as one collection drawn like ax.bar; the plotting library is
imported while `hopper run`'s workers run."""
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from orchestrator.app import plots  # noqa: E402
from orchestrator.runs import execute  # noqa: E402


def _pixels(fig):
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba()).copy()


def test_bars_are_the_rectangles_ax_bar_draws():
    x, heights, bottom = np.array([1, 2, 3, 5]), np.array([0.5, -0.2, 1.0, 0.3]), np.array([0.1, 0.0, 0.2, 0.0])
    art = plots.bars(plt.figure().add_subplot(), x, heights, 0.8, bottom, color="tab:red", label="loss")
    verts = [p.vertices[:4] for p in art.get_paths()]
    for v, xi, hi, bi in zip(verts, x, heights, bottom):
        assert np.allclose(sorted(set(v[:, 0])), [xi - 0.4, xi + 0.4])
        assert np.allclose(sorted(set(v[:, 1])), sorted([bi, bi + hi]))
    assert art.get_label() == "loss"
    # drawn: the same pixels as ax.bar's patches, limits included
    figs = []
    for draw in (lambda ax: ax.bar(x, heights, 0.8, bottom=bottom, color="tab:red", lw=0),
                 lambda ax: plots.bars(ax, x, heights, 0.8, bottom, color="tab:red")):
        fig = plt.figure(figsize=(3, 2), dpi=50)
        draw(fig.add_subplot())
        figs.append(_pixels(fig))
        plt.close(fig)
    assert (figs[0] != figs[1]).any(axis=2).mean() < 0.01


class _Outcome:
    reason = "t_end"


class _Done:
    def __init__(self, name, saw):
        self.name, self.saw, self.outcome = name, saw, _Outcome()


def _waiting_run(task):
    """A worker's run that waits (up to 20 s) for the file the parent makes meanwhile."""
    name, flag = task
    for _ in range(400):
        if flag.exists():
            return _Done(name, True)
        time.sleep(0.05)
    return _Done(name, False)


def test_meanwhile_runs_while_the_workers_run(monkeypatch, tmp_path):
    flag = tmp_path / "imported"
    monkeypatch.setattr(execute, "_execute", _waiting_run)
    out = execute.run_tasks([("a", flag), ("b", flag)], jobs=2, meanwhile=flag.touch)
    assert [(r.name, r.saw) for r in out] == [("a", True), ("b", True)]
    flag.unlink()   # one process: before the run
    out = execute.run_tasks([("a", flag)], jobs=1, meanwhile=flag.touch)
    assert out[0].saw


def test_a_figure_after_tight_layout_is_drawn_once_with_the_same_pixels(tmp_path, monkeypatch):
    def figure():
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(4, 3), dpi=50)
        ax.plot([0, 1, 2], [3, 1, 2], label="a")
        bx.set_ylabel("speed at apex [m/s]")
        ax.legend()
        fig.tight_layout()
        return fig

    draws = []
    inner = matplotlib.figure.Figure.draw
    monkeypatch.setattr(matplotlib.figure.Figure, "draw", lambda self, r: (draws.append(1), inner(self, r))[1])
    fig = figure()
    fig.savefig(tmp_path / "plain.png", dpi=50)   # what savefig does after tight_layout: a dry draw first
    assert len(draws) == 2
    plt.close(fig)
    draws.clear()
    fig = figure()
    plots.save(fig, tmp_path / "once.png", dpi=50)
    assert len(draws) == 1
    plt.close(fig)
    once, plain = (matplotlib.image.imread(tmp_path / n) for n in ("once.png", "plain.png"))
    assert once.shape == plain.shape and (once == plain).all()   # the same pixels (at PNG_COMPRESSION)


def test_figures_are_written_at_the_fast_png_level_with_the_default_pixels(tmp_path):
    """plots.save writes PNGs deflated at PNG_COMPRESSION = 1 (the zlib header's FLEVEL is 0,
    "fastest"; savefig's default is level 6, FLEVEL 2) with the pixels of the default."""
    import struct

    def idat_flevel(path):
        data = path.read_bytes()
        at = 8
        while at < len(data):
            length, kind = struct.unpack(">I4s", data[at:at + 8])
            if kind == b"IDAT":
                return data[at + 9] >> 6   # the zlib stream's FLG byte: FLEVEL in its top two bits
            at += 12 + length
        raise AssertionError("no IDAT chunk in %s" % path)

    fig, ax = plt.subplots(figsize=(3, 2), dpi=50)
    ax.plot([0, 1, 2], [3, 1, 2])
    plots.save(fig, tmp_path / "ours.png", dpi=50)
    fig.savefig(tmp_path / "default.png", dpi=50)
    plt.close(fig)
    assert idat_flevel(tmp_path / "ours.png") == 0
    assert idat_flevel(tmp_path / "default.png") == 2
    ours, default = (matplotlib.image.imread(tmp_path / n) for n in ("ours.png", "default.png"))
    assert ours.shape == default.shape and (ours == default).all()


def test_run_figures_are_made_at_the_resolution_they_are_saved_at(tmp_path, monkeypatch):
    """Each figure of a run folder is made at plots.DPI and saved at it, so `tight_layout`
    measures the text at the size it is drawn (made at matplotlib's default of 100 dpi and
    saved at 120, the four took 11 % more time, and the draw measured every text again)."""
    from orchestrator.runs.spec import load_scenario
    from tests.conftest import SCENARIO

    path = tmp_path / "viz.toml"
    path.write_text(SCENARIO)
    results = execute.run_scenario(load_scenario(str(path)), str(tmp_path / "out"), jobs=1, progress=False)
    seen = []
    inner = plots.save
    monkeypatch.setattr(plots, "save", lambda fig, p, dpi: (seen.append((fig.dpi, dpi)), inner(fig, p, dpi))[1])
    paths = plots.plot_runs(results, str(tmp_path / "out"), parallel=False)
    assert len(seen) == len(paths) == len(plots.PLOTS)
    assert seen == [(plots.DPI, plots.DPI)] * len(plots.PLOTS)
    assert matplotlib.rcParams["figure.dpi"] != plots.DPI   # not matplotlib's default: set by plots
