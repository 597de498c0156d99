"""Batch vectorization of image collections on a Dask cluster.

Each image is one Dask task running :func:`gradmesh.pipeline.vectorize_image`
on a worker, which reads the image itself: inputs must be on storage every
worker sees, under the same absolute path.  The task returns the bytes of the
output files and the client process writes them, each atomically, as the
results arrive; so only the client needs to see the output directory, and
neither a worker that dies nor an interrupted batch leaves a partial file.

A worker that dies while running an image (killed, out of memory) makes the
scheduler run the image again on another worker, up to
:data:`ALLOWED_FAILURES` times for a cluster made by :func:`local_cluster`
(an existing cluster uses its scheduler's
``distributed.scheduler.allowed-failures``, default also 3); after that the
image is a failed row.  Exceptions in the task (a bad image) are not retried:
they are caught in the task and reported as failed rows, since the same
input fails the same way again.

Classes
-------
Job
    One image: where it is read from and where its outputs go.

Functions
---------
plan
    Find the images named by files, directories and glob patterns, and their outputs.
local_cluster
    A ``LocalCluster`` of one single-threaded worker process per core.
connect
    A client of an existing cluster or of a new local one.
run_batch
    Vectorize the jobs that are not up to date, write outputs and ``batch.csv``.
"""

from __future__ import annotations

import csv
import glob
import io
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager as ContextManager, contextmanager
from dataclasses import dataclass

from ._atomic import atomic_write, remove_stale
from ._text import one_line
from .names import IMAGE_EXTENSIONS
from .pipeline import Vectorized, VectorizeOptions, vectorize_image, write_outputs

__all__ = ["ALLOWED_FAILURES", "COLUMNS", "IMAGE_EXTENSIONS", "Job", "available_cores",
           "connect", "local_cluster", "plan", "run_batch", "up_to_date"]


#: Worker deaths an image survives on a :func:`local_cluster` (Dask's
#: ``allowed-failures``): it is run at most ``ALLOWED_FAILURES + 1`` times.
ALLOWED_FAILURES = 3

#: Columns of ``batch.csv``.
COLUMNS = ("input", "output", "status", "reason", "width", "height", "nodes", "faces", "bytes",
           "psnr", "seconds")

CSV_NAME = "batch.csv"
RENDER_SUFFIX = ".render.png"
# Seconds between rewrites of batch.csv while images finish (each rewrite is
# atomic, so a killed batch leaves the rows of the last one).
CSV_INTERVAL = 1.0


@dataclass(frozen=True)
class Job:
    """One image of a batch.

    Attributes
    ----------
    input : str
        The path as found from the command line (the CSV's ``input``).
    source : str
        Its absolute path, which the workers read.
    output : str
        The mesh file.
    render : str or None
        The rendered image, if renders are asked for.
    """

    input: str
    source: str
    output: str
    render: str | None


def _reason(exc: BaseException) -> str:
    """A failure's one-line reason; unexpected kinds of error are named."""
    text = one_line(exc)
    if isinstance(exc, (ValueError, OSError)) or text == type(exc).__name__:
        return text
    return f"{type(exc).__name__}: {text}"


def _images_in(directory: str, recursive: bool) -> list[str]:
    """Image files (by extension) in ``directory``, sorted; broken links and other
    non-directories with an image extension too, so that they fail visibly."""
    found = []
    for root, dirs, files in os.walk(directory):
        dirs.sort()
        found += [os.path.join(root, f) for f in sorted(files)
                  if f.lower().endswith(IMAGE_EXTENSIONS)]
        if not recursive:
            break
    return found


def _pattern_root(pattern: str) -> str:
    """The directory part of ``pattern`` before its first wildcard."""
    parts = []
    for part in pattern.split(os.sep)[:-1]:
        if glob.has_magic(part):
            break
        parts.append(part)
    return os.sep.join(parts) or ("." if not pattern.startswith(os.sep) else os.sep)


def _find(inputs: Iterable[str], recursive: bool) -> list[tuple[str, str]]:
    """``(path, name relative to its input)`` for every image named by ``inputs``."""
    found = []
    for item in inputs:
        if os.path.isdir(item):
            found += [(p, os.path.relpath(p, item)) for p in _images_in(item, recursive)]
        elif os.path.lexists(item):
            found.append((item, os.path.basename(item)))
        elif glob.has_magic(item):
            root = _pattern_root(item)
            matches = sorted(glob.glob(item, recursive=recursive))
            if not matches:
                raise ValueError(f"no files match {item!r}")
            for m in matches:
                if os.path.isdir(m):
                    found += [(p, os.path.relpath(p, root)) for p in _images_in(m, recursive)]
                else:
                    found.append((m, os.path.relpath(m, root)))
        else:
            raise ValueError(f"no such file or directory: {item!r}")
    return found


def plan(inputs: Sequence[str], out_dir: str, *, recursive: bool = False,
         render: bool = False, mesh_suffix: str = ".json") -> list[Job]:
    """The jobs of a batch, in input order.

    Parameters
    ----------
    inputs : sequence of str
        Image files (taken whatever their extension), directories (their
        images by :data:`IMAGE_EXTENSIONS`, subdirectories too if
        ``recursive``) and glob patterns (``**`` matches subdirectories if
        ``recursive``).
    out_dir : str
        Outputs mirror the input names under it: ``DIR/a/b.png`` given as
        ``DIR`` gives ``out_dir/a/b.json``; a file gives ``out_dir/NAME.json``;
        a pattern's matches keep their path below the pattern's fixed part.
        Files inside ``out_dir`` are never inputs.
    render : bool
        Also plan ``NAME.render.png``.
    mesh_suffix : str
        Extension of the mesh files.

    Returns
    -------
    list of Job
        Each image once, even if named twice.

    Raises
    ------
    ValueError
        If an input does not exist or a pattern matches nothing, no image is
        found, or two images would write the same output.
    """
    out_abs = os.path.abspath(out_dir)
    jobs, by_output, seen, inside = [], {}, set(), 0
    for path, rel in _find(inputs, recursive):
        source = os.path.abspath(path)
        if os.path.commonpath([source, out_abs]) == out_abs:
            inside += 1
            continue
        if source in seen:
            continue
        seen.add(source)
        if rel.startswith(os.pardir + os.sep):  # a pattern like a/*/../b.png: keep it in out_dir
            rel = os.path.basename(rel)
        stem = os.path.join(out_dir, os.path.splitext(rel)[0])
        job = Job(path, source, stem + mesh_suffix, stem + RENDER_SUFFIX if render else None)
        if job.output in by_output:
            raise ValueError(f"{by_output[job.output]!r} and {path!r} would both write "
                             f"{job.output!r}; rename one or run them separately")
        by_output[job.output] = path
        jobs.append(job)
    if not jobs:
        raise ValueError(f"no images found in {', '.join(map(repr, inputs))}"
                         + (f" outside the output directory {out_dir!r}" if inside else ""))
    return jobs


def up_to_date(job: Job) -> bool:
    """Whether every output of ``job`` exists and is newer than its input."""
    try:
        t_in = os.stat(job.source).st_mtime_ns
        return all(os.stat(p).st_mtime_ns > t_in for p in (job.output, job.render) if p)
    except OSError:
        return False


def available_cores() -> int:
    """Cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def local_cluster(n_workers: int | None = None, **kwargs):
    """A ``distributed.LocalCluster`` of single-threaded worker processes on the loopback.

    One worker process per core by default, one thread each, with
    ``NUMBA_NUM_THREADS=1`` so the workers do not oversubscribe the cores,
    the HTTP server (dashboard, if bokeh is installed) on a free loopback port, and
    ``allowed-failures`` = :data:`ALLOWED_FAILURES`.
    The workers ignore SIGINT (see :func:`dask_setup`).  ``kwargs`` go to
    ``LocalCluster``.
    """
    import logging

    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
        options = dict(n_workers=n_workers or available_cores(), threads_per_worker=1,
                       processes=True, host="127.0.0.1", dashboard_address="127.0.0.1:0",
                       silence_logs=logging.ERROR, env={"NUMBA_NUM_THREADS": "1"},
                       preload=[__name__])
        return LocalCluster(**(options | kwargs))


def dask_setup(worker) -> None:
    """Worker preload hook: ignore SIGINT.

    Ctrl-C in a terminal reaches the whole process group; the client handles
    it and closes the cluster, where the workers would each print a
    KeyboardInterrupt traceback.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def connect(scheduler: str | None = None, n_workers: int | None = None) -> Iterator:
    """A ``distributed.Client`` of the cluster at ``scheduler`` (``tcp://HOST:PORT``), or
    of a new :func:`local_cluster` of ``n_workers`` (closed on exit)."""
    from distributed import Client

    if scheduler:
        with Client(scheduler) as client:  # connect timeout: distributed.comm.timeouts.connect
            yield client
    else:
        with local_cluster(n_workers) as cluster, Client(cluster) as client:
            yield client


def _numba_threads(client) -> dict[str, int]:
    """Numba threads per worker address: the host's cores shared among its worker threads."""
    workers = client.scheduler_info(n_workers=-1)["workers"]
    cores = client.run(available_cores)
    per_host: dict[str, int] = {}
    for w in workers.values():
        per_host[w["host"]] = per_host.get(w["host"], 0) + w["nthreads"]
    return {a: max(1, cores.get(a, 1) // per_host[w["host"]]) for a, w in workers.items()}


def use_threads(threads: dict[str, int]) -> None:
    """On a worker: numba's threads as :func:`_numba_threads` gave them for this worker."""
    import numba
    from distributed import get_worker

    n = threads.get(get_worker().address, 1)
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))


def _task(source: str, options: VectorizeOptions, threads: dict[str, int]) -> Vectorized | str:
    """Run on a worker: the result, or the one-line reason it failed."""
    use_threads(threads)
    try:
        return vectorize_image(source, options)
    except Exception as exc:  # one bad image is a failed row, not a failed batch
        return _reason(exc)


def _row(job: Job, status: str, reason: str = "", r: Vectorized | None = None) -> dict:
    row = dict.fromkeys(COLUMNS, "")
    row.update(input=job.input, output=job.output, status=status, reason=reason)
    if r is not None:
        row.update(width=r.width, height=r.height, nodes=r.nodes, faces=r.faces,
                   bytes=len(r.mesh_bytes), psnr=round(r.psnr, 4), seconds=round(r.seconds, 3))
    return row


def _skipped_row(job: Job, previous: dict[str, dict]) -> dict:
    """A skipped image keeps the figures of the run that made its output, if known."""
    row = _row(job, "skipped")
    old = previous.get(job.input)
    if old and old.get("output") == job.output and old.get("status") in ("ok", "skipped"):
        row.update({k: old.get(k, "") for k in COLUMNS[4:]})
    else:
        row["bytes"] = os.path.getsize(job.output)
    return row


def _read_csv(path: str) -> dict[str, dict]:
    try:
        with open(path, encoding="utf-8", newline="") as f:
            return {r["input"]: r for r in csv.DictReader(f)}
    except (OSError, ValueError, KeyError, csv.Error):
        return {}  # a missing or foreign file only loses the carried-over figures


def _write_csv(path: str, rows: Iterable[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    with atomic_write(path, "w") as f:
        f.write(buf.getvalue())


def _killed_reason(exc) -> str:
    return (f"its worker died each of the {exc.allowed_failures + 1} times it ran "
            f"(Dask allowed-failures = {exc.allowed_failures})")


def _finish(job: Job, fut, killed_worker: type) -> dict:
    """Write a finished job's outputs; its row."""
    try:
        r = fut.result()
    except killed_worker as exc:
        return _row(job, "failed", _killed_reason(exc))
    except Exception as exc:  # lost connection, cancelled, ...
        return _row(job, "failed", _reason(exc))
    if not isinstance(r, Vectorized):
        return _row(job, "failed", r)
    try:
        os.makedirs(os.path.dirname(job.output) or ".", exist_ok=True)
        write_outputs(r, job.output, job.render)
    except OSError as exc:
        return _row(job, "failed", f"cannot write output: {_reason(exc)}")
    return _row(job, "ok", r=r)


def run_batch(jobs: Sequence[Job], options: VectorizeOptions, out_dir: str, *,
              connect: Callable[[], ContextManager], force: bool = False,
              on_start: Callable[[int, int], None] | None = None,
              on_row: Callable[[dict], None] | None = None) -> list[dict]:
    """Vectorize ``jobs`` on Dask and write their outputs and ``out_dir/batch.csv``.

    Parameters
    ----------
    jobs : sequence of Job
        From :func:`plan`.
    options : VectorizeOptions
        ``options.render`` must be ``".png"`` if the jobs have renders.
    out_dir : str
        Created if missing; ``batch.csv`` goes there.
    connect : callable
        Returns a context manager giving a ``distributed.Client`` (such as
        :func:`connect`); called only if some job is not up to date.
    force : bool
        Redo jobs whose outputs are newer than their inputs.
    on_start : callable, optional
        ``on_start(to_do, skipped)`` once the work is known.
    on_row : callable, optional
        Called with each vectorized image's row as it completes.

    Returns
    -------
    list of dict
        The rows of ``batch.csv`` (keys :data:`COLUMNS`), in job order:
        status ``ok``, ``skipped`` or ``failed`` with a one-line reason.

    Notes
    -----
    ``batch.csv`` is rewritten (atomically) as images finish, at most every
    :data:`CSV_INTERVAL` seconds after the first, and at the end.  If
    interrupted (``KeyboardInterrupt``), the outputs written so far are
    whole, ``batch.csv`` lists the images finished so far, and the exception
    propagates; a rerun does the rest.  A batch killed outright leaves whole
    outputs and the rows of ``batch.csv``'s last rewrite; the rerun deletes
    the temporary files its writes in progress left.
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    os.makedirs(out_dir, exist_ok=True)
    csv_path = os.path.join(out_dir, CSV_NAME)
    remove_stale([csv_path] + [p for j in jobs for p in (j.output, j.render) if p])
    previous = _read_csv(csv_path)
    rows: dict[int, dict] = {}
    todo = []
    for i, job in enumerate(jobs):
        if not force and up_to_date(job):
            rows[i] = _skipped_row(job, previous)
        else:
            todo.append(i)
    if on_start:
        on_start(len(todo), len(rows))
    try:
        if todo:
            with connect() as client:
                threads = _numba_threads(client)
                # Larger files first: the last images to finish are then small ones.
                futures = {client.submit(_task, jobs[i].source, options, threads, pure=False,
                                         priority=os.path.getsize(jobs[i].source)
                                         if os.path.isfile(jobs[i].source) else 0): i
                           for i in todo}
                written = -float("inf")
                for fut in as_completed(futures):
                    i = futures[fut]
                    rows[i] = _finish(jobs[i], fut, KilledWorker)
                    fut.release()
                    if time.monotonic() - written >= CSV_INTERVAL:
                        _write_csv(csv_path, (rows[i] for i in sorted(rows)))
                        written = time.monotonic()
                    if on_row:
                        on_row(rows[i])
    finally:
        _write_csv(csv_path, (rows[i] for i in sorted(rows)))
    return [rows[i] for i in range(len(jobs))]
