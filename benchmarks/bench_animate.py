"""Wall and CPU time of `hopper animate` on the whole Fig. 7 x-MP run (16 s, 25 fps at real
time: 401 frames), as GIF and as MP4 (when an ffmpeg is there), in a fresh process each time.
Median of repeats; the CPU time (user + sys of the child) is beside it, as the wall time grows
when other work shares the cores. Target: well under a minute.

    python benchmarks/bench_animate.py [--repeat 3] [--results DIR]
"""
import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time


def cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--results", default=None, help="a Fig. 7 results folder (default: run it now)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.results
        if folder is None:
            folder = os.path.join(tmp, "fig7")
            subprocess.run([sys.executable, "-m", "orchestrator.app.cli", "run", "--quiet", "--out", folder], check=True,
                           capture_output=True)
        formats = ["gif"]
        try:
            import imageio_ffmpeg  # noqa: F401
            formats.append("mp4")
        except ImportError:
            pass
        for fmt in formats:
            walls, cpus = [], []
            for k in range(args.repeat):
                out = os.path.join(tmp, "a%d.%s" % (k, fmt))
                c0, t0 = cpu(), time.perf_counter()
                res = subprocess.run([sys.executable, "-m", "orchestrator.app.cli", "animate", folder, "--run", "xmp",
                                      "-o", out], capture_output=True, text=True)
                walls.append(time.perf_counter() - t0)
                cpus.append(cpu() - c0)
                if res.returncode != 0:
                    sys.exit("hopper animate failed (%d): %s" % (res.returncode, res.stderr[-2000:]))
            print("hopper animate fig7 xmp, 16 s at 25 fps (401 frames) -> %s: wall median %.1f s (min %.1f, max %.1f), "
                  "CPU median %.1f s, %d runs, file %.1f MB" % (fmt.upper(), statistics.median(walls), min(walls),
                                                                max(walls), statistics.median(cpus), len(walls),
                                                                os.path.getsize(out) / 1e6))


if __name__ == "__main__":
    main()
