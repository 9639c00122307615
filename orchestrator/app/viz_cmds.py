"""The `hopper animate` and `hopper plot` subcommands (argument parsing and error reporting;
the work is in orchestrator.app.animate and orchestrator.app.plot_cmd)."""
from __future__ import annotations

import argparse
import sys

ANIMATE_HELP = """\
Draw one run of a results folder (`hopper run --out DIR`) as it hopped: the body, the leg
(spring) and the hip angle gamma, the foot (red while static friction holds it), the vertical
ground force as an arrow, the ground with the regions of the scenario shaded and labelled
(k_g, max lambda), the craters each contact deepens and leaves (permanent depth y_e; none on
ground with max lambda = 1), the time, hop and set points. Under the scene a strip shows the
same ground magnified, in mm. Frames are taken every SPEED/FPS s of simulated time from --from
to --to: floor((TO - FROM) * FPS / SPEED) + 1 frames. A GIF is written with Pillow; an MP4
needs an ffmpeg (pip install imageio-ffmpeg, or one on PATH)."""

PLOT_HELP = """\
Plot recorded variables of a results folder, one panel per VAR, the runs overlaid, against
time (default) or --x VAR, with the regions of ground shaded and labelled (k_g, max lambda).
VAR is a column of DIR/<run>.csv (robot.y, terrain.F_g, controller.tau_s, ...), a column of
DIR/hops.csv as hops.NAME (one value per apex, e.g. hops.apex_height), or a bare name when one
variable ends in it (F_g). An unknown name is reported with the names that exist."""


def add_commands(subparsers) -> None:
    """Register `animate` and `plot` on the `hopper` parser's subparsers."""
    an = subparsers.add_parser("animate", help="a run of a results folder as a GIF or MP4 animation",
                               description=ANIMATE_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    an.add_argument("dir", metavar="RESULTS_DIR", help="a folder written by `hopper run --out DIR`")
    an.add_argument("--run", default=None, help="which run (default: the first in DIR/hops.csv)")
    an.add_argument("--from", dest="t_from", type=float, default=None, metavar="T",
                    help="first simulated time shown, s (default: the start of the run)")
    an.add_argument("--to", dest="t_to", type=float, default=None, metavar="T",
                    help="last simulated time shown, s (default: the end of the run)")
    an.add_argument("--speed", type=float, default=1.0, metavar="X",
                    help="simulated seconds per second of video (default 1: real time; 0.25: four times slower)")
    an.add_argument("--fps", type=int, default=25, help="frames per second of video (default 25)")
    an.add_argument("-o", "--output", default=None, metavar="FILE",
                    help="FILE.gif or FILE.mp4 (default: RESULTS_DIR/<run>.gif)")
    an.add_argument("--frame", nargs=2, default=None, metavar=("T", "FILE.png"),
                    help="also save the frame nearest simulated time T as a PNG")
    an.set_defaults(func=_animate)
    pl = subparsers.add_parser("plot", help="plot recorded variables of a results folder",
                               description=PLOT_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("dir", metavar="RESULTS_DIR", help="a folder written by `hopper run --out DIR`")
    pl.add_argument("vars", nargs="+", metavar="VAR", help="variables to plot, one panel each")
    pl.add_argument("--run", action="append", default=None, metavar="NAME",
                    help="a run to draw (repeat for several; default: every run of the folder)")
    pl.add_argument("--x", default=None, metavar="VAR",
                    help="the variable on the x axis (default: time; hops.hop when every VAR is per hop)")
    pl.add_argument("-o", "--output", default=None, metavar="FILE",
                    help="the figure to write, .png, .pdf or .svg (default: RESULTS_DIR/plot_<VARs>.png)")
    pl.set_defaults(func=_plot)


def _animate(args) -> int:
    from .animate import animate
    from .results import ResultsError

    frame = None
    if args.frame is not None:
        try:
            frame = (args.frame[1], float(args.frame[0]))
        except ValueError:
            print("error: --frame %s: T must be a time in s" % args.frame[0], file=sys.stderr)
            return 2
    try:
        r = animate(args.dir, args.run, args.t_from, args.t_to, args.speed, args.fps, args.output, frame_png=frame)
    except ResultsError as exc:
        print("error: %s" % exc, file=sys.stderr)
        return 2
    print("wrote %s: run %s, t = %g to %g s at speed %g, %d frames at %d fps (%.1f s)" % (
        r["path"], r["run"], r["from"], r["to"], args.speed, r["frames"], args.fps, r["seconds"]))
    return 0


def _plot(args) -> int:
    from .plot_cmd import plot
    from .results import ResultsError

    try:
        path = plot(args.dir, args.vars, args.run, args.x, args.output)
    except ResultsError as exc:
        print("error: %s" % exc, file=sys.stderr)
        return 2
    print(path)
    return 0
