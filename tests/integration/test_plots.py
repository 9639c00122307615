"""The figures' helpers: bars as one collection drawn like ax.bar; the plotting library is
imported while `hopper run`'s workers run, without pyplot and (in the hopper command's own
process) without the artists' generated set() docs, to the same pixels; PNGs written by
png.encode with savefig's pixels."""
import subprocess
import sys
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


def _chunks(data: bytes):
    """(kind, body) of each chunk of a PNG file, read by hand (not by the encoder under test)."""
    import struct

    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    at, out = 8, []
    while at < len(data):
        length, kind = struct.unpack(">I4s", data[at:at + 8])
        out.append((kind, data[at + 8:at + 8 + length]))
        at += 12 + length
    return out


def _idat(data: bytes) -> bytes:
    return b"".join(body for kind, body in _chunks(data) if kind == b"IDAT")


def test_figures_are_written_at_the_fast_png_level_with_the_default_pixels(tmp_path):
    """plots.save writes PNGs deflated at PNG_COMPRESSION = 1 (the zlib header's FLEVEL is 0,
    "fastest"; savefig's default is level 6, FLEVEL 2) through png.encode (every row with the
    Up filter; Pillow's encoder mixes the five), with the pixels of savefig's file."""
    import zlib

    fig, ax = plt.subplots(figsize=(3, 2.3), dpi=50)   # 114.99999999999999 px: the canvas has 115, int() 114
    ax.plot([0, 1, 2], [3, 1, 2])
    ax.set_title("λ = 1.5")
    plots.save(fig, tmp_path / "ours.png", dpi=50)
    fig.savefig(tmp_path / "default.png", dpi=50)
    plt.close(fig)
    ours, default = ((tmp_path / n).read_bytes() for n in ("ours.png", "default.png"))
    assert _idat(ours)[1] >> 6 == 0 and _idat(default)[1] >> 6 == 2   # the FLG byte: FLEVEL in its top bits
    width = int.from_bytes(_chunks(ours)[0][1][:4], "big")
    rows = zlib.decompress(_idat(ours))
    assert set(rows[::1 + 4 * width]) == {2}   # each row's first byte: its filter type
    a, b = (matplotlib.image.imread(tmp_path / n) for n in ("ours.png", "default.png"))
    assert a.shape == b.shape and (a == b).all()


def test_figures_savefig_must_write_are_written_by_savefig(tmp_path, monkeypatch):
    """A figure saved at another resolution than it was made at, or with savefig.bbox = tight,
    goes to savefig's own PNG (its size is savefig's); a transparent one keeps its alpha."""
    def figure(**kw):
        fig, ax = plt.subplots(figsize=(3, 2), dpi=50)
        ax.plot([0, 1, 2], [3, 1, 2])
        ax.set_ylabel("apex height [m]")
        if kw.get("transparent"):
            fig.patch.set_alpha(0.0)
            ax.patch.set_alpha(0.3)
        return fig

    cases = {"other_dpi": ({}, 80, {}), "tight": ({}, 50, {"savefig.bbox": "tight"}),
             "transparent": ({"transparent": True}, 50, {})}
    for name, (kw, dpi, rc) in cases.items():
        with matplotlib.rc_context(rc):
            fig = figure(**kw)
            plots.save(fig, tmp_path / ("%s_ours.png" % name), dpi=dpi)
            fig.savefig(tmp_path / ("%s_default.png" % name), dpi=dpi)
            plt.close(fig)
        a, b = (matplotlib.image.imread(tmp_path / ("%s_%s.png" % (name, n))) for n in ("ours", "default"))
        assert a.shape == b.shape and (a == b).all(), name
    a = matplotlib.image.imread(tmp_path / "transparent_ours.png")
    assert a[..., 3].min() == 0.0 and 0 < a[..., 3].max() < 1.0   # the alpha of figure and axes kept
    assert _idat((tmp_path / "transparent_ours.png").read_bytes())[1] >> 6 == 0   # through png.encode
    assert _idat((tmp_path / "tight_ours.png").read_bytes())[1] >> 6 == 0   # savefig's, at PNG_COMPRESSION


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


def test_png_encode_writes_up_filtered_rows_that_pillow_decodes_to_the_same_pixels(tmp_path):
    """png.encode against a decoder it shares nothing with (Pillow, which also checks every
    chunk's CRC) and against the Up filter done by hand on a 2 x 3 image."""
    import io
    import zlib

    import pytest
    from PIL import Image

    from orchestrator.app import png

    tiny = np.array([[[10, 20, 30, 255], [0, 0, 0, 0], [255, 255, 255, 128]],
                     [[5, 20, 40, 255], [1, 2, 3, 4], [0, 255, 1, 128]]], np.uint8)
    data = png.encode(tiny, dpi=120, text={"Software": "test", "Title": "café"})
    rows = zlib.decompress(_idat(data))
    by_hand = bytes([2, 10, 20, 30, 255, 0, 0, 0, 0, 255, 255, 255, 128,
                     2, 251, 0, 10, 0, 1, 2, 3, 4, 1, 0, 2, 0])   # row 2 minus row 1, mod 256
    assert rows == by_hand
    kinds = [kind for kind, _ in _chunks(data)]
    assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and b"pHYs" in kinds
    Image.open(io.BytesIO(data)).verify()   # signature, chunk order and CRCs
    image = Image.open(io.BytesIO(data))
    assert image.mode == "RGBA" and image.size == (3, 2)
    assert (np.asarray(image) == tiny).all()
    assert image.info["Software"] == "test" and image.info["Title"] == "café"
    phys = dict(_chunks(data))[b"pHYs"]
    assert phys == (4724).to_bytes(4, "big") * 2 + b"\x01"   # 120 / 0.0254 m pixels per metre, rounded
    assert image.info["dpi"] == pytest.approx((120, 120), abs=0.02)
    rng = np.random.default_rng(1)
    noise = rng.integers(0, 256, (37, 51, 4), dtype=np.uint8)
    assert (np.asarray(Image.open(io.BytesIO(png.encode(noise, level=6)))) == noise).all()
    for bad in (np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 4)), np.zeros((0, 4, 4), np.uint8)):
        with pytest.raises(ValueError, match=r"\(height, width, 4\).*uint8.*not \(%d, 4, %d\)" % bad.shape[::2]):
            png.encode(bad)


def test_plots_subplots_are_pyplots_without_pyplot():
    """plots.subplots: pyplot.subplots' figure and axes (the same pixels), on an Agg canvas of
    its own and outside pyplot's registry; importing plots does not import pyplot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    figs = []
    for make in (plt.subplots, plots.subplots):
        fig, (ax, bx) = make(2, 1, figsize=(3, 2.5), dpi=50, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
        ax.plot([0, 1, 2], [3, 1, 2], "o-", label="a")
        bx.step([0, 1, 2], [1, 0, 1], where="mid")
        ax.legend()
        fig.tight_layout()
        figs.append(fig)
    assert isinstance(figs[1].canvas, FigureCanvasAgg)
    assert figs[1] not in [plt.figure(n) for n in plt.get_fignums()] and figs[0] in [plt.figure(n) for n in plt.get_fignums()]
    assert (_pixels(figs[0]) == _pixels(figs[1])).all()
    plt.close(figs[0])
    code = "import sys; from orchestrator.app import plots; print('matplotlib.pyplot' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout == "False\n"


ARTISTS = r"""
import hashlib, inspect, io, sys
from orchestrator.app import artist_docs
if sys.argv[1] == "lean":
    assert artist_docs.install()
from orchestrator.app import plots
import matplotlib.lines, matplotlib.patches
fig, ax = plots.subplots(figsize=(3, 2), dpi=50)
line, = ax.plot([0, 1, 2], [3, 1, 2])
line.set(lw=3, c="r", label="a")   # set() with aliases
ax.bar([1], [1], label="b")
ax.legend()
ax.set_title("hip torque per hop")
fig.tight_layout()
raw = io.BytesIO()
fig.savefig(raw, format="rgba", dpi=50)
method = matplotlib.lines.Line2D.set
print(str(inspect.signature(method))[:20], method.__qualname__, matplotlib.patches.Rectangle.set.__qualname__,
      line.get_linewidth(), line.get_color(),
      any(type(f) is artist_docs._SkipSetDocs for f in sys.meta_path), hashlib.sha256(raw.getvalue()).hexdigest())
"""


def test_the_hopper_commands_matplotlib_skips_the_set_docs_to_the_same_pixels():
    """artist_docs.install: each artist class keeps a set() of its own (a subclass of a
    subclass too: Rectangle of Patch) that takes every property and alias as before; only
    its generated signature and docstring are not made; a figure's pixels are the same; the
    finder removes itself once used."""
    out = {}
    for mode in ("lean", "plain"):
        res = subprocess.run([sys.executable, "-c", ARTISTS, mode], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr[-2000:]
        out[mode] = res.stdout.split()
    lean, plain = out["lean"], out["plain"]
    assert lean[0:2] == ["(self,", "**kwargs)"] and plain[0:3] == ["(self,", "*,", "agg_filter"]
    assert lean[2:] == plain[3:] and lean[2:7] == ["Line2D.set", "Rectangle.set", "3.0", "r", "False"]


def test_only_the_hopper_command_skips_them():
    """console() (the hopper command) installs the skip before its command runs; importing
    the package (a user's session) does not, and neither does install() once matplotlib's
    artists are imported (as here)."""
    from orchestrator.app import artist_docs

    code = ("from orchestrator.app import cli\n"
            "def main():\n    import inspect, matplotlib.lines\n"
            "    print(inspect.signature(matplotlib.lines.Line2D.set))\n    return 0\n"
            "cli.main = main\ncli.console()")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout == "(self, **kwargs)\n"
    finders = list(sys.meta_path)
    assert artist_docs.install() is False and sys.meta_path == finders
    assert str(__import__("inspect").signature(matplotlib.lines.Line2D.set)).startswith("(self, *, agg_filter")
    assert artist_docs.skip(object()) is False   # no Artist there: nothing replaced
