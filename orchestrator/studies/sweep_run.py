"""Running a sweep on Dask distributed: runs in tasks of up to eight, results on disk as they arrive.

- Cluster: without a scheduler address a LocalCluster with one single-threaded worker process
  per core (or `workers`); with one, the tasks go to that cluster. Workers need this project
  importable (and pythonfmu, fmpy) but not the files: the FMUs travel inside a WorkerPlugin.
- FMUs extracted and instantiated once per worker: the plugin carries the three .fmu archives;
  its setup writes and extracts them into a temporary folder of that worker and keeps the Fmu
  objects until the worker closes (teardown frees and removes them). A run takes an instance
  of each from the worker's pool (ReusedFmu), and when the run ends (the master's `finally`)
  the instance is terminated and reset (fmi2Reset: pythonfmu builds the slave object afresh,
  every parameter at its default) and goes back to the pool for the next run, instead of being
  freed: 0.3 ms instead of 12 to 23 ms of instantiation per FMU. An instance that cannot be
  reset (after fmi2Fatal) is freed, and the next run instantiates a new one.
- Tasks: neighbouring runs of the sweep go in one task (batch_size: up to MAX_BATCH, while
  every worker still gets 20 tasks), which runs them in turn; a task costs some 12 ms of
  scheduler, client and worker time besides its runs, a tenth of a 25-hop run.
- Isolation: a task never raises; a run that falls, meets an FMU error or raises becomes a row
  with its outcome and reason. A task lost with its worker becomes an "exception" row for each
  of its runs.
- On disk, in DIR: runs/<run_id>.json, written atomically by the client as each run ends;
  runs.parquet, rebuilt from them (this sweep's runs, in sweep order) at the end or on Ctrl-C;
  sweep.json, what the sweep was (name, axes, run ids). Resume: a run whose JSON exists is
  not submitted again (delete the file to redo it). An interrupted run writes nothing.
"""
from __future__ import annotations

import copy
import hashlib
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass

from distributed.diagnostics.plugin import WorkerPlugin

from .. import files
from ..engine import interrupt
from ..engine.fmu import Fmu, forget_folder
from ..packaging import build
from ..runs import folder
from ..runs.reference_run import run_reference
from ..runs.wiring import run_cosim
from .sweep import RESULT_COLUMNS, SWEEP_ENGINES, Sweep, failure_row, inputs_of, run_id, run_row

_WORKER_FMUS: dict = {}
"""Per worker process: plugin key -> {name: ReusedFmu}, filled by FmuPlugin.setup."""
_WORKER_FOLDERS: dict = {}
"""key -> the worker's FMU folder (owner recorded): each run's scratch folder is made inside it,
so a worker killed mid-run leaves nothing the next worker's setup does not remove."""


class ReusedFmu:
    """An extracted FMU whose instances are reset and kept for the next run instead of freed:
    what run_cosim needs of an Fmu (`variables`, `instance(name)`), with a pool behind it."""

    def __init__(self, fmu: Fmu):
        self.fmu = fmu
        self.variables = fmu.variables
        self.idle: list = []
        self.created = 0     # instances made (for tests: one per worker unless one was lost)

    def instance(self, name: str, logging: bool = True):
        if self.idle:
            slave = self.idle.pop()
            slave.messages.clear()
            slave.name = name     # errors name this run's instance (the log sink keeps its key)
            return slave
        slave = self.fmu.instance(name, logging)
        self.created += 1
        sink, free = slave.name, slave.free

        def recycle():
            """The master's free(): terminate and reset, back to the pool; freed if that fails."""
            if not slave.instantiated:
                return
            try:
                slave.terminate()
            except Exception:
                pass
            try:
                slave.reset()
            except Exception:
                free()
                return
            self.idle.append(slave)
        def release():
            slave.name = sink
            free()
        slave.free = recycle
        slave.release = release
        return slave

    def close(self):
        while self.idle:
            self.idle.pop().release()


# --- the worker side ---------------------------------------------------------------------------
class FmuPlugin(WorkerPlugin):
    """Ships the FMU archives to every worker (also to workers that join later) and extracts
    them there once; `key` is a hash of the archives, so a rebuilt FMU is a new plugin."""

    def __init__(self, archives: dict):
        self.archives = archives
        self.key = fmu_key(archives)
        self.name = "hopper-fmus-%s" % self.key
        self.folder = None

    def setup(self, worker=None):
        files.remove_orphans(tempfile.gettempdir(), "hopper_worker_fmus_")
        self.folder = tempfile.mkdtemp(prefix="hopper_worker_fmus_")
        files.claim_owner(self.folder)
        fmus = {}
        for name, data in self.archives.items():
            path = os.path.join(self.folder, "%s.fmu" % name)
            with open(path, "wb") as f:
                f.write(data)
            fmus[name] = ReusedFmu(Fmu(path, unzip_dir=os.path.join(self.folder, name)))
        _WORKER_FMUS[self.key] = fmus
        _WORKER_FOLDERS[self.key] = self.folder

    def teardown(self, worker=None):
        _WORKER_FOLDERS.pop(self.key, None)
        for fmu in _WORKER_FMUS.pop(self.key, {}).values():
            fmu.close()
            forget_folder(fmu.fmu.resources)
        if self.folder:
            shutil.rmtree(self.folder, ignore_errors=True)


def fmu_key(archives: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(archives):
        h.update(name.encode())
        h.update(archives[name])
    return h.hexdigest()[:12]


RECORD = {"robot": {"E_act": "Real"}}
"""What a sweep run records: the row needs only the actuator work between samples
(sweep.positive_work); the rest of the default record would be read and dropped."""


def run_task(spec, engine: str, key: str | None = None) -> dict:
    """One run on a worker: the result row (sweep.run_row), never an exception. `key` names
    the worker's extracted FMUs (FmuPlugin); the reference engine needs none."""
    t0, cpu0 = time.perf_counter(), time.thread_time()
    try:
        with tempfile.TemporaryDirectory(prefix="hopper_run_", dir=_WORKER_FOLDERS.get(key)) as work:
            if engine == "reference":
                res = run_reference(spec, work, progress=False)
            else:
                if key not in _WORKER_FMUS:
                    raise RuntimeError("this worker has no FMUs %r (the FmuPlugin did not run here)" % key)
                res = run_cosim(spec, work, progress=False, fmus=_WORKER_FMUS[key], record=RECORD)
        row = run_row(spec, res.outcome, res.hops, res.header, res.samples)
    except Exception as exc:
        row = failure_row("exception", "%s: %s" % (type(exc).__name__, exc))
        row["wall"] = time.perf_counter() - t0
    row["cpu"] = time.thread_time() - cpu0
    return row


def run_batch(specs, key: str | None = None) -> list:
    """Several runs in one task, in turn, each on its spec's engine: their rows (run_task). A
    run that was interrupted ends the batch there (the runs after it are not started: they
    have no row, and a resume does them)."""
    rows = []
    for spec in specs:
        rows.append(run_task(spec, spec.engine, key))
        if rows[-1]["outcome"] == "interrupted":
            break
    return rows


MAX_BATCH = 8
"""The most runs one Dask task carries (batch_size)."""


def batch_size(runs: int, workers: int) -> int:
    """Runs per task: up to MAX_BATCH, so long as every worker still gets 20 tasks or more (the
    last tasks then leave a worker idle for less than a twentieth of the sweep). A task costs
    the scheduler, the client and the worker about 12 ms besides its run (measured on 200 runs
    of the fine map, README Performance), a tenth of a 25-hop run."""
    return max(1, min(MAX_BATCH, runs // (20 * max(1, workers))))


# --- results on disk -----------------------------------------------------------------------------
def run_file(out_dir: str, rid: str) -> str:
    return os.path.join(out_dir, "runs", "%s.json" % rid)


def write_json_atomic(path: str, data) -> None:
    files.make_folder(os.path.dirname(path) or ".")
    files.write_json(path, _plain(data), indent=1, sort_keys=True)


def read_run(out_dir: str, rid: str) -> dict | None:
    """A finished run's row from DIR/runs/<rid>.json, or None if it is not there (or torn)."""
    try:
        with open(run_file(out_dir, rid), encoding="utf-8") as f:
            row = json.load(f)
    except (OSError, ValueError):
        return None
    return row if row.get("run_id") == rid else None


def _plain(v):
    """JSON-safe: non-finite floats as null, numpy scalars as Python numbers."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_parquet(rows: list, path: str) -> None:
    """One row per run; columns: run_id, index, the inputs (sweep.inputs_of), the results
    (sweep.RESULT_COLUMNS). Written to a temporary file, then renamed."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    fields = [pa.field(c, _arrow_type([r.get(c) for r in rows])) for c in columns]
    table = pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in rows], schema=pa.schema(fields))
    with files.writing(path, "wb") as f:
        pq.write_table(table, f)


def _arrow_type(values):
    import pyarrow as pa
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.bool_()
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.int64()
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.float64()
    if not present:
        return pa.float64()
    return pa.string()


def read_table(path: str) -> list[dict]:
    """runs.parquet as a list of row dicts."""
    import pyarrow.parquet as pq
    return pq.read_table(path).to_pylist()


# --- the client side ----------------------------------------------------------------------------
@dataclass
class SweepReport:
    total: int
    skipped: int
    submitted: int
    interrupted: bool
    table: str
    rows: list
    wall: float

    def counts(self) -> dict:
        out = {}
        for r in self.rows:
            out[r["outcome"]] = out.get(r["outcome"], 0) + 1
        return out


def run_sweep(sweep: Sweep, out_dir: str, scheduler: str | None = None, workers: int | None = None,
              engine: str | None = None, progress: bool = True, client=None, overwrite: bool = False) -> SweepReport:
    """Run every run of `sweep` not yet in out_dir on Dask; write rows and runs.parquet.

    engine: "cosim" or "reference" for every run (default: each run's run.engine). client: an
    existing dask.distributed Client to use (then scheduler and workers are ignored). out_dir
    is locked meanwhile and must hold this sweep's results or none (runs.folder; overwrite:
    replace another study's). A file that cannot be written raises files.FileProblem."""
    if workers is not None and workers < 1:
        raise ValueError("workers = %r: must be >= 1 (worker processes)" % (workers,))
    with folder.claim(out_dir, "sweep", sweep.name, [s.name for s in sweep.specs], overwrite=overwrite):
        return _run_sweep(sweep, out_dir, scheduler, workers, engine, progress, client)


def _run_sweep(sweep, out_dir, scheduler, workers, engine, progress, client) -> SweepReport:
    start = time.perf_counter()
    specs = list(sweep.specs)
    if engine is not None:
        if engine not in SWEEP_ENGINES:
            raise ValueError("engine = %r: must be one of %s" % (engine, ", ".join(SWEEP_ENGINES)))
        specs = [_with_engine(s, engine, run_id) for s in specs]
    ids = [s.name for s in specs]
    os.makedirs(os.path.join(out_dir, "runs"), exist_ok=True)
    write_json_atomic(os.path.join(out_dir, "sweep.json"),
                      {"name": sweep.name, "description": sweep.description, "source": sweep.path,
                       "axes": sweep.axes, "runs": ids})
    done = {rid for rid in ids if read_run(out_dir, rid) is not None}
    todo = [(i, s) for i, s in enumerate(specs) if s.name not in done]
    interrupted = False
    if todo:
        interrupted = _execute(sweep, todo, out_dir, scheduler, workers, progress, client, len(done), len(specs))
    rows = [row for row in (read_run(out_dir, rid) for rid in ids) if row is not None]
    table = os.path.join(out_dir, "runs.parquet")
    if rows:
        with interrupt.deferred():   # written whole, also on the way out of an interrupted sweep
            write_parquet(rows, table)
    return SweepReport(len(specs), len(done), len(todo), interrupted, table, rows, time.perf_counter() - start)


def _with_engine(spec, engine, run_id):
    s = copy.copy(spec)
    s.engine = engine
    s.name = run_id(s)
    return s


def _execute(sweep, todo, out_dir, scheduler, workers, progress, client, n_done, n_total) -> bool:
    """Submit `todo` ((index, spec) pairs) and write each row as it arrives; True if interrupted."""
    from distributed import Client, as_completed

    own_cluster = None
    own_client = client is None
    try:
        if client is None:
            if scheduler:
                client = Client(scheduler)
            else:
                import dask
                from distributed import LocalCluster
                with dask.config.set(OWN_CLUSTER_CONFIG):   # the workers take it with them
                    own_cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                               processes=True, dashboard_address=None, silence_logs=logging.ERROR)
                client = Client(own_cluster)
    except KeyboardInterrupt:
        _close(client if own_client else None, own_cluster)
        return True
    except BaseException:
        _close(client if own_client else None, own_cluster)
        raise
    bar = Bar(sweep.name, n_total, n_done, enabled=progress)
    futures = {}
    try:
        key = None
        if any(s.engine != "reference" for _, s in todo):
            key = client_fmus(client)
        batch = uuid.uuid4().hex[:8]   # a fresh task key per submission: a redo computes again
        size = batch_size(len(todo), _worker_count(client))
        for j in range(0, len(todo), size):
            part = todo[j:j + size]   # neighbouring points of the sweep, so runs of similar length
            f = client.submit(run_batch, [s for _, s in part], key,
                              key="hopper-runs-%s-%d-%s" % (part[0][1].name, len(part), batch))
            futures[f] = part
        for f in as_completed(futures):   # as each finishes (a `wait` on all that remain, per
            part = futures[f]                # completion, costs the client O(runs) each time)
            try:
                rows = f.result()
            except Exception as exc:   # the task was lost (a worker died) or could not run
                rows = [failure_row("exception", "%s: %s" % (type(exc).__name__, exc))] * len(part)
            for (i, spec), row in zip(part, rows):
                if row["outcome"] != "interrupted":
                    full = {"run_id": spec.name, "index": i}
                    full.update(inputs_of(spec, sweep.axes))
                    full.update({k: row.get(k) for k in RESULT_COLUMNS})
                    write_json_atomic(run_file(out_dir, spec.name), full)
                bar.add(row["outcome"])
        bar.finish()
        return False
    except KeyboardInterrupt:
        bar.finish("interrupted")
        for f in futures:
            f.cancel()
        return True
    finally:
        _close(client if own_client else None, own_cluster)


OWN_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}
"""Dask settings of the LocalCluster a sweep starts itself (a cluster at --scheduler keeps its
own). Its dashboard is off, so what feeds it only costs: the workers' statistical profiler (it
takes the thread running the co-simulation's stack every 10 ms), the event-loop tick every
20 ms, the system monitor every 0.5 s and the nannies' memory checks every 0.1 s. Idle, the
client process took 38 ms of CPU a second and each worker 30, with these 8 and 25; 400 runs
of the fine map 15.6 -> 10.0 s of CPU besides the runs (README, Performance)."""


def _worker_count(client) -> int:
    """The workers the client's scheduler has now (at least 1)."""
    try:
        return max(1, len(client.scheduler_info().get("workers", {})))
    except Exception:   # a scheduler that cannot say: count one
        return 1


def _close(client, cluster) -> None:
    """Close what this sweep opened; a second Ctrl-C or SIGTERM meanwhile waits (the worker
    processes must not be left behind). The workers of our own cluster are told first to keep
    quiet about the scheduler going away: a worker's heartbeat can fall in the moment the
    scheduler has closed and the worker not yet, and it logs that as an error with a traceback
    (dask/distributed#7105; one in a 10,000-run sweep here)."""
    with interrupt.deferred(then=False):
        if client is not None and cluster is not None:
            try:
                client.run(_quiet_at_close, on_error="ignore")
            except Exception:   # a worker already gone: nothing to quiet
                pass
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _quiet_at_close() -> None:
    """In a worker of our own cluster, as it closes: its lost-scheduler messages off."""
    for name in ("distributed.worker", "distributed.core", "distributed.comm"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def client_fmus(client) -> str:
    """Build the FMUs if needed and register them with every worker (FmuPlugin); their key."""
    paths = build.ensure_built(log=lambda msg: print(msg, file=sys.stderr))
    archives = {p.stem: p.read_bytes() for p in paths}
    plugin = FmuPlugin(archives)
    client.register_plugin(plugin, name=plugin.name)
    return plugin.key


class Bar:
    """A progress bar on stderr, redrawn in place on a terminal; elsewhere a line every 10 %."""

    def __init__(self, label, total, done=0, stream=sys.stderr, enabled=True):
        self.label, self.total, self.skipped, self.stream, self.enabled = label, total, done, stream, enabled
        self.done, self.failed = done, 0
        self.start = time.perf_counter()
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.last_decile = -1

    def add(self, outcome):
        self.done += 1
        if outcome not in ("settled", "not_settled"):
            self.failed += 1
        self.draw()

    def text(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        elapsed = time.perf_counter() - self.start
        ran = self.done - self.skipped
        eta = elapsed / ran * (self.total - self.done) if ran else math.nan
        return "%s [%-30s] %d/%d runs (%d skipped, %d not completed)  %s elapsed, eta %s" % (
            self.label, "#" * int(30 * frac), self.done, self.total, self.skipped, self.failed,
            _clock(elapsed), _clock(eta))

    def draw(self):
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r" + self.text())
        else:
            decile = int(10 * self.done / max(1, self.total))
            if decile == self.last_decile:
                return
            self.last_decile = decile
            self.stream.write(self.text() + "\n")
        self.stream.flush()

    def finish(self, note=""):
        if not self.enabled or (not self.tty and not note and self.last_decile == 10):
            return   # the last line already said it
        self.stream.write(("\r" + self.text() if self.tty else self.text()) + (" " + note if note else "") + "\n")
        self.stream.flush()


def _clock(s) -> str:
    if not math.isfinite(s):
        return "--:--"
    s = int(round(s))
    return "%d:%02d:%02d" % (s // 3600, s % 3600 // 60, s % 60) if s >= 3600 else "%d:%02d" % (s // 60, s % 60)
