"""`hopper animate`: one run of a results folder drawn as it hopped, as a GIF (Pillow) or an MP4
(an ffmpeg: imageio-ffmpeg's, or one on PATH).

Each frame is the run at one time, interpolated linearly between the recorded samples (the
default record, decimation 20 of a 2e-4 s step, samples every 4 ms in contact and every 10 ms
step in flight: several samples per frame at 25 frames per second): the body, the leg (a
spring from the hip to the foot) and the hip angle gamma against the vertical, the foot, the
vertical ground force as an arrow, the ground with its craters, the regions of ground shaded
and labelled, and the time, hop and set points. Under the scene, a strip shows the same stretch
of ground magnified (heights in mm): the crater under the foot deepening during a contact, and
the craters left behind (permanent depth y_e, eqs. 9-10; none where max lambda = 1).

Frames are drawn with matplotlib's Agg backend onto one figure whose artists are updated, not
re-created, then quantised to a palette per frame and written by Pillow.

The deformed surface: a contact starts where the terrain's phase leaves -1 (free) and ends
where it returns; the crater of a contact is at the foot's x at its start (touchdowns within
FOOTPRINT reuse one spot, as in the terrain) and keeps the depth the terrain reports as the
surface under the foot (-surface_y, the y_e of the last impact instance). During a contact the
surface under the foot is the foot. Results without terrain.phase / terrain.surface_y (the
reference engine's) show the dip of each contact (F_g > 0) but no permanent craters.
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import time
from dataclasses import dataclass

import numpy as np
from matplotlib.colors import to_rgb

from . import plots
from . import results as rs

FPS = 25
MAX_FRAMES = 20_000
FOOTPRINT = 0.01            # m, the terrain's default: touchdowns closer than this share a crater
CRATER_HALF_WIDTH = 0.015   # m, drawn width of a crater (the model's contact is a point)
FOOT_RADIUS = 0.01          # m, drawn
BODY_RADIUS = 0.025         # m, drawn
ARC = 0.09                  # m, radius of the hip-angle arc
FORCE_SCALE = 1e-3          # m of arrow per N
VIEW_BEHIND, VIEW_AHEAD = 0.5, 0.7   # m of ground shown behind and ahead of the body
GROUND_DEPTH = 0.05         # m of ground band drawn below the undeformed surface
TRAIL = 1.0                 # s of body path drawn behind it
F_STANCE = 5.0              # N, the controller's default stance threshold, when phase is not recorded
SIZE = (8.0, 5.2)           # in, at DPI: 800 x 520 pixels (even, for MP4)
DPI = 100


class AnimateError(rs.ResultsError):
    pass


def frame_times(t_from: float, t_to: float, speed: float, fps: int) -> np.ndarray:
    """Simulation times of the frames: from t_from every speed/fps s while <= t_to, so that
    floor((t_to - t_from) fps / speed) + 1 frames play (t_to - t_from) / speed s of video."""
    n = int(math.floor((t_to - t_from) * fps / speed + 1e-9)) + 1
    return t_from + np.arange(n) * (speed / fps)


@dataclass
class Contacts:
    """The run's contacts in time order: sample index ranges [i0, i1], the crater's x (m),
    its depth before and after (m, >= 0)."""

    i0: np.ndarray
    i1: np.ndarray
    x: np.ndarray
    before: np.ndarray
    after: np.ndarray


def contacts(run: rs.Run) -> Contacts:
    """The contacts of a run and the craters they leave (module docstring)."""
    phase, F = run.col("terrain.phase"), run.col("terrain.F_g")
    xf, surf = run.col("robot.foot_x"), run.col("terrain.surface_y")
    on = (phase != -1) if phase is not None else (F > 0) if F is not None else np.zeros(len(run.t), bool)
    i0 = np.flatnonzero(on & ~np.r_[False, on[:-1]])
    i1 = np.flatnonzero(on & ~np.r_[on[1:], False])
    xs, before, after, spots = [], [], [], []   # spots: [x, depth]
    for a, b in zip(i0, i1):
        x = xf[a]
        spot = next((s for s in spots if abs(s[0] - x) < FOOTPRINT), None)
        if spot is None:
            spot = [x, 0.0]
            spots.append(spot)
        d0 = spot[1]
        d1 = max(d0, float(np.max(-surf[a:b + 1]))) if surf is not None else 0.0
        spot[1] = d1
        xs.append(spot[0])
        before.append(d0)
        after.append(d1)
    return Contacts(i0, i1, np.array(xs), np.array(before), np.array(after))


def _crater_profile(xg, cx, depth):
    """Surface height (m, <= 0) on the grid xg with craters of `depth` at cx (parabolic dips)."""
    if not len(cx):
        return np.zeros_like(xg)
    u = (xg[None, :] - cx[:, None]) / CRATER_HALF_WIDTH
    dips = depth[:, None] * np.clip(1.0 - u * u, 0.0, None)
    return -dips.max(axis=0)


class Signals:
    """What the frames draw, from the recorded samples: positions interpolated linearly,
    discrete states (phase, hop) held from the last sample."""

    def __init__(self, run: rs.Run):
        need = ("robot.x", "robot.y", "robot.foot_x", "robot.foot_y")
        missing = [n for n in need if not run.has(n)]
        if missing:
            raise AnimateError("run %r did not record %s: an animation needs %s" % (
                run.name, ", ".join(missing), ", ".join(need)))
        if len(run.t) < 2:
            raise AnimateError("run %r recorded %d sample(s): nothing to animate" % (run.name, len(run.t)))
        self.run = run
        self.t = run.t
        self.cols = {n: run.col(n) for n in need}
        F = run.col("terrain.F_g")
        self.cols["F"] = F if F is not None else np.zeros(len(self.t))
        phase = run.col("controller.phase")
        self.stance = phase.astype(int) == 1 if phase is not None else self.cols["F"] >= F_STANCE
        hop = run.col("controller.hop")
        self.hop = hop.astype(int) if hop is not None else rs.hop_of(run, self.t)
        self.contacts = contacts(run)
        self.apex_t = np.array([r["t"] for r in run.hops])

    def at(self, t: float) -> dict:
        tt = self.t
        v = {k: float(np.interp(t, tt, c)) for k, c in self.cols.items()}
        i = max(0, int(np.searchsorted(tt, t, side="right")) - 1)
        v["stance"] = bool(self.stance[i])
        v["hop"] = int(self.hop[i])
        c = self.contacts
        k_end = int(np.searchsorted(tt[c.i1], t, side="left"))   # contacts ended before t
        k_now = int(np.searchsorted(tt[c.i0], t, side="right")) - 1
        v["cx"], v["cdepth"] = c.x[:k_end], c.after[:k_end]
        v["contact"] = None
        if k_now >= k_end and 0 <= k_now < len(c.i0):   # in contact now: the foot is the surface
            v["contact"] = (v["robot.foot_x"], max(c.before[k_now], -v["robot.foot_y"]))
        hops = self.run.hops
        if hops:
            j = int(np.searchsorted(self.apex_t, t, side="right"))
            nxt = hops[min(j, len(hops) - 1)]        # the apex being aimed at
            v["h_des"], v["vx_des"] = nxt["h_des"], nxt["vx_des"]
            last = hops[j - 1] if j >= 1 else None
            v["apex"] = (last["apex_height"], last["apex_vx"]) if last is not None and last["hop"] >= 1 else None
        else:
            v["h_des"] = v["vx_des"] = math.nan
            v["apex"] = None
        return v


class Glyphs:
    """Monospace text stamped onto frames. Matplotlib lays out and rasterises every glyph of a
    Text at every draw, which would be most of a frame's time; here each character is rendered
    once per font size (an alpha mask, by matplotlib into an atlas), and a string is the masks
    side by side at the font's advance, blended into the frame in a colour."""

    def __init__(self, dpi: int):
        from matplotlib.font_manager import FontProperties, findfont, get_font
        self.dpi = dpi
        self.path = findfont(FontProperties(family="monospace"))
        self._font = get_font(self.path)
        self.atlases = {}
        self.strings = {}

    def _atlas(self, size: float):
        """(advance px, ascent px, {char: alpha mask}) of the font at `size` pt."""
        if size in self.atlases:
            return self.atlases[size]
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.font_manager import FontProperties
        self._font.set_size(size, self.dpi)
        adv = self._font.load_char(ord("M")).linearHoriAdvance / 65536.0
        em = size / 72.0 * self.dpi
        asc, desc, pad = int(math.ceil(1.05 * em)), int(math.ceil(0.35 * em)), 2
        cw, ch = int(math.ceil(adv)) + 2 * pad, asc + desc
        chars = "".join(chr(c) for c in range(32, 127)) + "γλ°±−"
        fig = Figure(figsize=(cw * len(chars) / self.dpi, ch / self.dpi), dpi=self.dpi)
        canvas = FigureCanvasAgg(fig)
        prop = FontProperties(fname=self.path, size=size)
        for k, c in enumerate(chars):
            fig.text((k * cw + pad) / (cw * len(chars)), desc / ch, c, fontproperties=prop, ha="left",
                     va="baseline", color="black")
        canvas.draw()
        gray = np.asarray(canvas.buffer_rgba())[:, :, 0].astype(np.float32)
        alpha = 1.0 - gray / 255.0
        masks = {c: alpha[:ch, k * cw:(k + 1) * cw] for k, c in enumerate(chars)}
        self.atlases[size] = (adv, asc, pad, masks)
        return self.atlases[size]

    def mask(self, text: str, size: float) -> np.ndarray:
        """The alpha mask (rows, columns) of a line of text."""
        key = (text, size)
        if key in self.strings:
            return self.strings[key]
        adv, asc, pad, masks = self._atlas(size)
        blank = masks[" "]
        ch, cw = blank.shape
        out = np.zeros((ch, int(math.ceil(adv * len(text))) + 2 * pad + 1), np.float32)
        for k, c in enumerate(text):
            x = int(round(k * adv))
            m = masks.get(c, masks["?"])
            np.maximum(out[:, x:x + cw], m, out=out[:, x:x + cw])
        if len(self.strings) > 4000:
            self.strings.clear()
        self.strings[key] = out
        return out

    def stamp(self, frame: np.ndarray, text: str, x: float, y: float, size: float, color, ha="left",
              va="baseline", box=False):
        """Blend `text` (lines split at \\n) into frame (rows, cols, 3 uint8) at pixel (x, y),
        y from the top; ha/va as matplotlib's (va: top, center, bottom, baseline)."""
        adv, asc, pad, _ = self._atlas(size)
        lines = text.split("\n")
        masks = [self.mask(line, size) for line in lines]
        lh = masks[0].shape[0]
        w = max(m.shape[1] for m in masks) - 2 * pad
        h = lh * len(lines)
        left = x - {"left": 0.0, "center": 0.5, "right": 1.0}[ha] * w
        top = {"top": y, "center": y - 0.5 * h, "bottom": y - h, "baseline": y - asc}[va]
        left, top = int(round(left)), int(round(top))
        if box:
            b = 4
            r0, r1 = max(0, top - b), min(frame.shape[0], top + h + b)
            c0, c1 = max(0, left - b), min(frame.shape[1], left + w + b)
            region = frame[r0:r1, c0:c1]
            region[:] = (0.15 * region + 0.85 * 255).astype(np.uint8)
            region[[0, -1], :] = 180
            region[:, [0, -1]] = 180
        col = np.asarray(color, np.float32)
        for k, m in enumerate(masks):
            r, c = top + k * lh, left - pad
            r0, c0 = max(r, 0), max(c, 0)
            r1, c1 = min(r + m.shape[0], frame.shape[0]), min(c + m.shape[1], frame.shape[1])
            if r1 <= r0 or c1 <= c0:
                continue
            a = m[r0 - r:r1 - r, c0 - c:c1 - c, None]
            dst = frame[r0:r1, c0:c1]
            dst[:] = (dst * (1.0 - a) + col * a).astype(np.uint8)


class Renderer:
    """One matplotlib figure for all frames. The axes, their labels and ticks are drawn once
    (the background); draw(t) restores it, moves the artists of the scene and draws only them
    (blitting), and returns the frame as RGB. The scene is in camera coordinates: x relative
    to the body, so the axes never move; a ruler on the strip gives the ground's x."""

    def __init__(self, sig: Signals, title: str):
        import matplotlib
        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle, Polygon, Rectangle, Wedge

        self.sig = sig
        run = sig.run
        self.fig = Figure(figsize=SIZE, dpi=DPI)
        self.canvas = FigureCanvasAgg(self.fig)
        W, H = SIZE
        main, strip = [0.08, 0.34, 0.9, 0.53], [0.08, 0.095, 0.9, 0.21]
        self.ax = ax = self.fig.add_axes(main)
        self.sx = sx = self.fig.add_axes(strip)
        width = VIEW_BEHIND + VIEW_AHEAD
        y_lo = -GROUND_DEPTH
        ax.set_ylim(y_lo, y_lo + width * (main[3] * H) / (main[2] * W))     # equal scales in x and y
        for axis in (ax, sx):
            axis.set_xlim(-VIEW_BEHIND, VIEW_AHEAD)
            axis.set_xticks([])
        ax.set_ylabel("height [m]")
        self.title = title
        c = sig.contacts
        deepest = max([1.0] + [-1e3 * float(np.min(sig.cols["robot.foot_y"][a:b + 1])) for a, b in zip(c.i0, c.i1)])
        sx.set_ylim(-1.15 * deepest, 0.4 * deepest)
        self.y_strip = sx.get_ylim()
        sx.axhline(0.0, color="0.5", lw=0.6, ls=":", zorder=1)
        sx.set_ylabel("ground [mm]")
        sx.set_xlabel("x [m]   (strip: the ground magnified; dotted: undeformed surface)", fontsize=9, labelpad=16)
        d = []   # the scene's artists, drawn in this order

        def add(artist):
            artist.set_animated(True)
            d.append(artist)
            return artist

        # regions: the ground band coloured in the scene, the strip shaded and labelled
        self.regions = []
        big = 1e3
        for k, reg in enumerate(run.regions):
            x0, x1 = max(reg.x0, -big), min(reg.x1, big)
            band = add(ax.add_patch(Rectangle((x0, y_lo), x1 - x0, -y_lo, lw=0,
                                              color=plots.region_color(k, strong=True))))
            shade = add(sx.add_patch(Rectangle((x0, 0), x1 - x0, 1, lw=0, color=plots.region_color(k),
                                               transform=sx.get_xaxis_transform())))
            label = reg.label
            self.regions.append([x0, x1, band, shade, label, None])
        for reg in self.regions[:-1]:   # boundaries over every region's shade
            reg[5] = add(sx.axvline(reg[1], color="0.3", lw=0.9, ls="--"))
        self.earth = add(sx.add_patch(Polygon(np.zeros((3, 2)), closed=True, facecolor="#8b5a2b", alpha=0.35,
                                              edgecolor="none")))
        (self.s_surface,) = [add(a) for a in sx.plot([], [], color="#5b3a1a", lw=1.2)]
        (self.s_foot,) = [add(a) for a in sx.plot([], [], "o", color="0.1", ms=5)]
        (self.ruler,) = [add(a) for a in sx.plot([], [], color="0.2", lw=0.8, transform=sx.get_xaxis_transform(),
                                                 clip_on=False)]
        self.air = add(ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, facecolor="white", edgecolor="none")))
        (self.surface,) = [add(a) for a in ax.plot([], [], color="#5b3a1a", lw=1.5)]
        (self.h_line,) = [add(a) for a in ax.plot([], [], color="tab:green", ls="--", lw=1)]
        (self.trail,) = [add(a) for a in ax.plot([], [], color="tab:blue", lw=0.8, alpha=0.5)]
        (self.vertical,) = [add(a) for a in ax.plot([], [], color="0.45", lw=0.8, ls=":")]
        self.arc = add(ax.add_patch(Wedge((0, 0), ARC, -90, -90, facecolor="tab:purple", alpha=0.35,
                                          edgecolor="tab:purple", lw=1)))
        (self.leg,) = [add(a) for a in ax.plot([], [], color="0.25", lw=2.2, solid_capstyle="round")]
        (self.spring,) = [add(a) for a in ax.plot([], [], color="0.25", lw=1.2)]
        self.body = add(ax.add_patch(Circle((0, 0), BODY_RADIUS, facecolor="tab:blue", edgecolor="navy")))
        self.foot = add(ax.add_patch(Circle((0, 0), FOOT_RADIUS, facecolor="0.1", edgecolor="none")))
        self.arrow = add(ax.annotate("", xy=(0, 0), xytext=(0, 0), annotation_clip=False,
                                     arrowprops=dict(arrowstyle="-|>", color="tab:red", lw=2, mutation_scale=14)))
        self.glyphs = Glyphs(DPI)
        self.transforms = {"data": ax.transData, "axes": ax.transAxes, "strip-x": sx.get_xaxis_transform(),
                           "figure": self.fig.transFigure}
        self.scene = d
        self.spines = list(ax.spines.values()) + list(sx.spines.values())
        self.grid = np.linspace(-VIEW_BEHIND - 0.02, VIEW_AHEAD + 0.02, 700)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(self.fig.bbox)

    def draw(self, t: float) -> np.ndarray:
        v = self.sig.at(t)
        texts = []   # (text, (x, y), coordinates, size, colour, ha, va, box): stamped last
        x, y, xf, yf, F = v["robot.x"], v["robot.y"], v["robot.foot_x"], v["robot.foot_y"], v["F"]
        rx = xf - x                                  # foot, relative to the body (the camera)
        lo, hi = x - VIEW_BEHIND, x + VIEW_AHEAD     # ground shown, world x
        for x0, x1, band, shade, label, edge in self.regions:
            shown = x1 > lo and x0 < hi
            for a in (band, shade) + ((edge,) if edge is not None else ()):
                a.set_visible(shown)
            if shown:
                band.set_x(x0 - x)
                shade.set_x(x0 - x)
                a, b = max(x0, lo), min(x1, hi)
                if b - a > 0.3:
                    texts.append((label, (0.5 * (a + b) - x, 0.95), "strip-x", 8, "black", "center", "top", False))
                if edge is not None:
                    edge.set_xdata([x1 - x, x1 - x])
        cx, cd = v["cx"], v["cdepth"]
        near = (cx > lo - 0.05) & (cx < hi + 0.05)
        cx, cd = cx[near], cd[near]
        if v["contact"] is not None:
            cx, cd = np.r_[cx, v["contact"][0]], np.r_[cd, v["contact"][1]]
        xg = self.grid
        ys = _crater_profile(xg, cx - x, cd)
        self.surface.set_data(xg, ys)
        self.air.set_xy(np.r_[np.c_[xg, ys], [[xg[-1], 0.0005], [xg[0], 0.0005]]])
        self.s_surface.set_data(xg, ys * 1e3)
        self.earth.set_xy(np.r_[np.c_[xg, ys * 1e3], [[xg[-1], self.y_strip[0]], [xg[0], self.y_strip[0]]]])
        self.s_foot.set_data([rx], [yf * 1e3])
        ticks = np.arange(math.ceil(lo / 0.1), math.floor(hi / 0.1) + 1) * 0.1
        tx = np.repeat(ticks - x, 3)
        ty = np.tile([0.0, -0.025, np.nan], len(ticks))
        self.ruler.set_data(tx, ty)
        for m in np.arange(math.ceil(lo / 0.2), math.floor(hi / 0.2) + 1) * 0.2:
            texts.append(("%.1f" % m, (m - x, -0.06), "strip-x", 8, "black", "center", "top", False))
        # the robot: body, leg (rigid upper part, spring below), foot, hip angle
        dx, dy = rx, yf - y
        l = math.hypot(dx, dy)
        ux, uy = dx / l, dy / l
        nx, ny = -uy, ux
        self.body.center = (0.0, y)
        self.foot.center = (rx, yf + FOOT_RADIUS)
        self.foot.set_facecolor("tab:red" if v["stance"] else "0.1")
        top, end = 0.4 * l, l - 1.5 * FOOT_RADIUS
        zig = np.zeros(26)
        zig[1:-1] = 0.012 * (-1.0) ** np.arange(24)
        along = top + np.linspace(0.0, 1.0, 26) * (end - top)
        self.spring.set_data(ux * along + nx * zig, y + uy * along + ny * zig)
        self.leg.set_data([0.0, ux * top, np.nan, ux * end, rx], [y, y + uy * top, np.nan, y + uy * end, yf])
        gamma = math.atan2(dx, -dy)           # from the vertical, foot ahead > 0
        g = math.degrees(gamma)
        self.arc.set_center((0.0, y))
        self.arc.set_theta1(min(-90.0, -90.0 + g))
        self.arc.set_theta2(max(-90.0, -90.0 + g))
        self.vertical.set_data([0.0, 0.0], [y, y - 1.5 * ARC])
        side = 1.0 if gamma >= 0 else -1.0
        texts.append(("γ %+.1f°" % g, (side * 0.05, y - 0.8 * ARC), "data", 8, "tab:purple",
                      "left" if gamma >= 0 else "right", "center", False))
        sel = (self.sig.t >= t - TRAIL) & (self.sig.t <= t)
        self.trail.set_data(np.r_[self.sig.cols["robot.x"][sel], x] - x, np.r_[self.sig.cols["robot.y"][sel], y])
        shown = F > 0.5
        self.arrow.set_visible(shown)
        if shown:
            ax0 = rx + 0.035
            self.arrow.xy = (ax0, yf + F * FORCE_SCALE)
            self.arrow.set_position((ax0, yf))
            texts.append(("F_g %.0f N" % F, (ax0 + 0.012, yf + 0.5 * F * FORCE_SCALE), "data", 8, "tab:red",
                          "left", "center", False))
        h = v["h_des"]
        self.h_line.set_visible(math.isfinite(h))
        if math.isfinite(h):
            self.h_line.set_data([-VIEW_BEHIND, VIEW_AHEAD], [h, h])
            texts.append(("h_des", (VIEW_AHEAD - 0.01, h - 0.004), "data", 8, "tab:green", "right", "top", False))
        texts.append((self.title, (0.08, 0.975), "figure", 8, "0.35", "left", "top", False))
        texts.append(("t = %6.3f s   hop %3d   %s" % (t, v["hop"], "stance" if v["stance"] else "flight"),
                      (0.08, 0.925), "figure", 10, "black", "left", "top", False))
        lines = ["set points  h %.3f m  vx %.2f m/s" % (h, v["vx_des"])]
        if v["apex"] is not None:
            lines.append("last apex   h %.4f m  vx %.3f m/s" % v["apex"])
        texts.append(("\n".join(lines), (0.98, 0.975), "figure", 8, "black", "right", "top", False))
        self.canvas.restore_region(self.background)
        for a in self.scene:
            if a.get_visible():
                self.fig.draw_artist(a)
        for a in self.spines:
            self.fig.draw_artist(a)
        frame = np.array(np.asarray(self.canvas.buffer_rgba())[:, :, :3])
        rows = frame.shape[0]
        for text, xy, coords, size, color, ha, va, box in texts:
            px, py = self.transforms[coords].transform(xy)
            self.glyphs.stamp(frame, text, px, rows - py, size, np.array(to_rgb(color)) * 255, ha, va, box)
        return frame


def _writer(path: str, fps: int, size, samples=None):
    """A function taking RGB frames (None to finish) that writes `path` (.gif or .mp4).
    A GIF has one palette for all its frames, from `samples()` (a few RGB frames spread over
    the animation): colours stay the same from frame to frame and the light region shades
    are kept, which a per-frame octree palette merges into white."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".gif":
        from PIL import Image
        frames = []
        palette = None

        def add(rgb):
            if rgb is None:
                if frames:
                    frames[0].save(path, save_all=True, append_images=frames[1:], duration=1000.0 / fps, loop=0,
                                   optimize=False, disposal=1)
                return
            nonlocal palette
            if palette is None:
                sheet = np.concatenate([rgb] + (samples() if samples else []), axis=0)
                palette = Image.fromarray(sheet).quantize(colors=128, method=Image.Quantize.MEDIANCUT,
                                                          dither=Image.Dither.NONE)
            frames.append(Image.fromarray(rgb).quantize(palette=palette, dither=Image.Dither.NONE))
        return add
    if ext == ".mp4":
        exe = _ffmpeg()
        w, h = size
        proc = subprocess.Popen([exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                                 "-s", "%dx%d" % (w, h), "-r", str(fps), "-i", "-", "-c:v", "libx264",
                                 "-pix_fmt", "yuv420p", "-crf", "23", path], stdin=subprocess.PIPE)

        def add(rgb):
            if rgb is None:
                proc.stdin.close()
                if proc.wait() != 0:
                    raise AnimateError("-o %s: ffmpeg (%s) failed with exit code %d" % (path, exe, proc.returncode))
                return
            proc.stdin.write(np.ascontiguousarray(rgb).tobytes())
        return add
    raise AnimateError("-o %s: unknown format %r (write a .gif or an .mp4)" % (path, ext or "no extension"))


def _ffmpeg() -> str:
    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:   # not installed, or its binary missing
        exe = shutil.which("ffmpeg")
        if exe:
            return exe
    raise AnimateError("an MP4 needs ffmpeg: pip install imageio-ffmpeg (or put ffmpeg on PATH), "
                       "or write a .gif")


def window(run: rs.Run, t_from, t_to, speed: float, fps: int):
    """The checked time window (s) of an animation of `run`."""
    t0, t1 = float(run.t[0]), float(run.t[-1])
    t_from = t0 if t_from is None else t_from
    t_to = t1 if t_to is None else t_to
    if not (math.isfinite(speed) and speed > 0):
        raise AnimateError("--speed %r: must be a positive number (1 = real time, 0.25 = four times slower)"
                           % speed)
    if not 1 <= fps <= 100:
        raise AnimateError("--fps %r: must be between 1 and 100" % fps)
    for name, v in (("--from", t_from), ("--to", t_to)):
        if not (math.isfinite(v) and t0 - 1e-9 <= v <= t1 + 1e-9):
            raise AnimateError("%s %r: outside run %r, which recorded t = %g to %g s" % (name, v, run.name, t0, t1))
    if not t_to > t_from:
        raise AnimateError("--from %g --to %g: the window is empty (--to must be after --from)" % (t_from, t_to))
    n = int(math.floor((t_to - t_from) * fps / speed + 1e-9)) + 1
    if n > MAX_FRAMES:
        raise AnimateError("%d frames (%g s of run at --speed %g, %d fps): at most %d; choose a shorter window "
                           "with --from/--to or a higher --speed" % (n, t_to - t_from, speed, fps, MAX_FRAMES))
    return t_from, t_to


def animate(folder: str, run_name=None, t_from=None, t_to=None, speed: float = 1.0, fps: int = FPS,
            out=None, frame_png=None, log=None) -> dict:
    """Write the animation of one run of a results folder; returns {path, frames, seconds}.
    `frame_png`: also save the frame nearest this simulation time (s) as a PNG next to it."""
    run = rs.load(folder, [run_name] if run_name else None)[0]
    t_from, t_to = window(run, t_from, t_to, speed, fps)
    out = out or os.path.join(folder, "%s.gif" % run.name)
    for path in (out,) + ((frame_png[0],) if frame_png else ()):
        parent = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(parent):
            raise AnimateError("%s: folder %s does not exist" % (path, parent))
    sig = Signals(run)
    rend = Renderer(sig, "run %s of %s   (speed x%g)" % (run.name, os.path.basename(os.path.normpath(folder)),
                                                         speed))
    w, h = rend.canvas.get_width_height()
    times = frame_times(t_from, t_to, speed, fps)

    def samples():   # frames for the palette: spread over the window, some in stance
        stance = sig.t[(sig.t >= t_from) & (sig.t <= t_to) & sig.stance]
        picks = list(np.linspace(t_from, t_to, 5)) + list(stance[np.linspace(0, len(stance) - 1, 3).astype(int)]
                                                         if len(stance) else [])
        return [rend.draw(float(t)).copy() for t in picks]

    add = _writer(out, fps, (w, h), samples)
    t_png = None
    if frame_png is not None:
        t_png = times[int(np.argmin(np.abs(times - frame_png[1])))]
    wall = time.perf_counter()
    for k, t in enumerate(times):
        rgb = rend.draw(float(t))
        if t == t_png:
            from PIL import Image
            Image.fromarray(np.array(rgb)).save(frame_png[0])
        add(rgb.copy())
        if log and k % 100 == 0:
            log("frame %d / %d" % (k, len(times)))
    add(None)
    return {"path": out, "frames": len(times), "seconds": time.perf_counter() - wall, "run": run.name,
            "from": t_from, "to": t_to}
