"""Monte Carlo over an optimized Latin Hypercube (paper section 3.2), chunked, resumable, parallel.

Design
------
:func:`olhs_design` draws ``n`` points of an optimized Latin Hypercube from a generator seeded
with ``seed`` and maps the unit cube linearly onto the parameter ranges; the same seed gives
the same design.  The design (:func:`unit_olhs`) is a *latinized* scrambled Sobol' sequence:
the first ``n`` points of Owen-scrambled Sobol' (scipy.stats.qmc.Sobol), each coordinate
replaced by its rank, jittered inside its stratum, so that every one of the ``n`` strata of
every parameter holds exactly one point (a Latin Hypercube) while the points keep the Sobol'
spread.  Its centred discrepancy (3 parameters) is a fifth of a plain LHS's at n = 150 and a
twentieth at n = 1000; against scipy's ``optimization="random-cd"`` LHS it is 1.3e-4 : 1.1e-4 at
n = 150, 1.3e-5 : 2.2e-5 at n = 500 and 1.2e-6 : 3.4e-6 at n = 2000, and it
costs milliseconds where random-cd costs about 1 ms per point and far more on a busy machine
(10k points: 10-80 s, longer than the Monte Carlo it serves).  It is stored in the run folder
(a resumed run never draws it again) and cached by (method, d, n, seed, scipy version) in the
cache folder (``cache_dir``, else ``$LAPSIM_CACHE_DIR``, else ``~/.cache/lapsim``).

Evaluation
----------
:func:`run_monte_carlo` cuts the design into chunks of ``chunk_size`` samples (fixed
boundaries ``[k*chunk, (k+1)*chunk)``) and costs each chunk with one call of the objective's
``evaluate(params, workers=1)`` (for lapsim: ``qss_batch(..., return_speed=True)`` and
``compare.speed_rmse_batch``), so no more than ``chunk_size x n_points`` speeds exist at once per
process.  A chunk is always one single-process solve of the same rows, whoever computes it, so
local, Dask and resumed runs give bit-identical costs.

* local (default): a pool of forked processes, one per core (at most two), each evaluating whole
  chunks with a single-process ``qss_batch`` and costing them itself, so that only the N costs
  travel back (shipping the speed traces between processes costs more than solving the laps).
  One process per core and ``workers=1`` inside: no oversubscription.  Without fork (or with
  one core) the chunks run in this process.
* Dask: ``dask="local"`` starts a ``distributed.LocalCluster`` (one single-threaded worker
  process per core), ``dask="tcp://host:port"`` connects to a running scheduler, or pass a
  ``distributed.Client``.  Every chunk is one task; inside a task ``qss_batch`` runs in one
  process (``workers=1``: the cluster is the parallelism).  The objective is scattered once.

Run folder (``run_dir``)
------------------------
Results stream to disk as chunks finish, each file written atomically (temporary file +
rename), so a killed run leaves only whole files:

* ``manifest.json``: format version, seed, n, chunk size, names, ranges and a fingerprint
  (SHA-256 of the objective's own fingerprint, the names, ranges, seed, n and chunk size);
* ``design.npy``: the (n, d) design in parameter units;
* ``chunk_00000.npz`` ...: ``start``, ``stop``, ``rmse`` [m/s], ``lap_time`` [s], ``fingerprint``.

``resume=True`` requires a manifest with the same fingerprint (else :class:`EstimationError`),
keeps every valid chunk file and computes only the missing ones: chunks are computed from the
same design rows with the same chunk boundaries, so the answer is identical to an
uninterrupted run.  Without ``resume`` an existing run folder is emptied of these files first.

Progress: a tqdm bar on stderr (``progress=None``: only when stderr is a terminal).

Lower boundary and density (paper Fig. 6)
-----------------------------------------
:func:`lower_boundary` bins one parameter over its range and takes the minimum cost per bin:
the lower edge of the error cloud.  Its minimum (refined by a parabola through the lowest bin
and its two neighbours) is the paper's estimate: the value at which *some* combination of the
other parameters fits best, rather than the single luckiest sample.  :func:`density_estimate`
is the median (and the 25-75 % spread) of the parameter over the best ``fraction`` of the
samples: where the small errors are dense.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import io
import json
import logging
import math
import multiprocessing as mp
import os
import sys
import threading
import warnings
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import scipy
from scipy.stats import qmc
from tqdm import tqdm

from lapsim._io import atomic_write_bytes, atomic_write_text
from lapsim.errors import EstimationError

FORMAT_VERSION = 1
DEFAULT_CHUNK = 2500          # largest default chunk: qss_batch's own column chunk
MANIFEST = "manifest.json"
DESIGN = "design.npy"
CHUNK_PATTERN = "chunk_{:05d}.npz"


# ============================================================================ design
def olhs_design(ranges: Mapping[str, tuple[float, float]], n: int, seed: int | np.random.SeedSequence = 0,
                *, cache_dir: str | os.PathLike | None = None) -> np.ndarray:
    """(n, d) optimized Latin Hypercube over ``ranges`` (name -> (lo, hi)), in parameter units.

    ``cache_dir``: where to cache the unit design (see :func:`unit_olhs`).
    """

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise EstimationError(f"the number of samples must be a whole number >= 1 (got {n!r})")
    names = list(ranges)
    if not names:
        raise EstimationError("no parameters to sample")
    lo = np.array([ranges[k][0] for k in names], float)
    hi = np.array([ranges[k][1] for k in names], float)
    return lo + unit_olhs(len(names), int(n), seed, cache_dir=cache_dir) * (hi - lo)


_DESIGN_METHOD = "latinized-scrambled-sobol-1"   # in the cache key: a new construction, a new file


def _cache_dir(cache_dir=None) -> Path | None:
    """The design cache folder: ``cache_dir``, else $LAPSIM_CACHE_DIR, else ~/.cache/lapsim
    (``"off"`` or an empty value disables the cache)."""
    value = os.fspath(cache_dir) if cache_dir is not None else os.environ.get("LAPSIM_CACHE_DIR")
    if value is not None:
        return Path(value) if value.strip() and value.strip().lower() != "off" else None
    return Path.home() / ".cache" / "lapsim"


def _latinized_sobol(d: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, d) Latin Hypercube from the ranks of Owen-scrambled Sobol' points (see the module)."""
    try:
        sobol = qmc.Sobol(d=d, scramble=True, rng=rng)
    except TypeError:  # scipy < 1.15 calls it seed
        sobol = qmc.Sobol(d=d, scramble=True, seed=rng)
    with warnings.catch_warnings():
        # the first n points of the sequence, n not a power of 2: still a low-discrepancy set,
        # and the ranks below make it an exact Latin Hypercube whatever n is
        warnings.simplefilter("ignore", UserWarning)
        points = sobol.random(n)
    ranks = np.argsort(np.argsort(points, axis=0, kind="stable"), axis=0, kind="stable")
    unit = (ranks + rng.random((n, d))) / n
    return np.minimum(unit, np.nextafter(1.0, 0.0))


def unit_olhs(d: int, n: int, seed=0, *, cache_dir: str | os.PathLike | None = None) -> np.ndarray:
    """(n, d) optimized LHS in the unit cube (latinized scrambled Sobol'), cached on disk.

    The cache key is (construction, d, n, seed, scipy version); a cached design equals a fresh
    one.  ``cache_dir`` overrides ``$LAPSIM_CACHE_DIR`` (default ``~/.cache/lapsim``; ``"off"``
    disables the cache).
    """
    rng = np.random.default_rng(seed)
    state = json.dumps(rng.bit_generator.state, sort_keys=True, default=str)
    key = hashlib.sha256(f"{_DESIGN_METHOD}|{d}|{n}|{state}|{scipy.__version__}".encode()).hexdigest()[:24]
    folder = _cache_dir(cache_dir)
    path = folder / f"olhs-d{d}-n{n}-{key}.npy" if folder is not None else None
    if path is not None and path.is_file():
        try:
            unit = np.load(path, allow_pickle=False)
            if unit.shape == (n, d) and np.all((unit >= 0) & (unit < 1)):
                return unit
        except (OSError, ValueError):
            pass
    unit = _latinized_sobol(d, n, rng)
    if path is not None:
        try:
            atomic_write_bytes(path, _npy_bytes(unit))
        except OSError:
            pass   # no cache here: nothing lost but time
    return unit


def default_chunk(n: int) -> int:
    """Chunk size for n samples: half of them, at most DEFAULT_CHUNK (it depends on n only, so that
    the chunking, and with it every cost bit for bit, is the same on any machine and cluster)."""
    return int(min(DEFAULT_CHUNK, max(1, math.ceil(n / 2))))


def chunk_bounds(n: int, chunk_size: int) -> list[tuple[int, int]]:
    """Fixed chunk boundaries ``[(0, c), (c, 2c), ...]`` covering ``range(n)``."""
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise EstimationError(f"the chunk size must be a whole number >= 1 (got {chunk_size!r})")
    return [(a, min(n, a + int(chunk_size))) for a in range(0, n, int(chunk_size))]


# ============================================================================ results
@dataclass
class MonteCarloResult:
    names: list[str]
    ranges: dict[str, tuple[float, float]]
    samples: np.ndarray          # (n, d) parameter values
    rmse: np.ndarray             # (n,) time-weighted speed RMSE, m/s
    lap_time: np.ndarray         # (n,) s
    seed: int
    chunk_size: int
    run_dir: Path | None = None
    chunks_computed: int = 0
    chunks_loaded: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def best_index(self) -> int:
        """Index of the lowest finite cost (the first one on ties)."""
        cost = np.where(np.isfinite(self.rmse), self.rmse, np.inf)
        return int(np.argmin(cost))

    def best(self) -> dict[str, float]:
        i = self.best_index
        return {k: float(self.samples[i, j]) for j, k in enumerate(self.names)}


# ============================================================================ run folder
def _fingerprint(objective, names, ranges, seed, n, chunk_size) -> str:
    h = hashlib.sha256()
    own = getattr(objective, "fingerprint", None)
    h.update(str(own() if callable(own) else own).encode())
    h.update(json.dumps({"names": list(names), "ranges": {k: [float(a), float(b)] for k, (a, b) in ranges.items()},
                         "seed": int(seed), "n": int(n), "chunk": int(chunk_size),
                         "version": FORMAT_VERSION}, sort_keys=True).encode())
    return h.hexdigest()


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _write_chunk(run_dir: Path, k: int, a: int, b: int, rmse, lap_time, fingerprint: str) -> None:
    atomic_write_bytes(run_dir / CHUNK_PATTERN.format(k),
                       _npz_bytes(start=np.int64(a), stop=np.int64(b), rmse=np.asarray(rmse, float),
                                  lap_time=np.asarray(lap_time, float), fingerprint=np.str_(fingerprint)))


def _read_chunk(path: Path, a: int, b: int, fingerprint: str):
    """(rmse, lap_time) of a stored chunk, or None when the file is not a valid chunk of this run."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if (int(z["start"]), int(z["stop"])) != (a, b) or str(z["fingerprint"]) != fingerprint:
                return None
            rmse, lap_time = np.asarray(z["rmse"], float), np.asarray(z["lap_time"], float)
    except (OSError, ValueError, KeyError, EOFError):
        return None
    if rmse.shape != (b - a,) or lap_time.shape != (b - a,):
        return None
    return rmse, lap_time


def _clear_run(run_dir: Path) -> None:
    for p in list(run_dir.glob("chunk_*.npz")) + [run_dir / MANIFEST, run_dir / DESIGN]:
        if p.is_file():
            p.unlink()


def check_resumable(run_dir: str | os.PathLike) -> None:
    """EstimationError unless ``run_dir`` holds a run to resume (its manifest); the CLI asks
    before the work starts, :func:`run_monte_carlo` again when it opens the folder."""
    if not (Path(run_dir) / MANIFEST).is_file():
        raise EstimationError(f"--resume: no run to resume in {run_dir} (no {MANIFEST}); run without --resume")


def _prepare_run_dir(run_dir: Path, manifest: dict, design_fn: Callable[[], np.ndarray], resume: bool
                     ) -> tuple[np.ndarray, list[str]]:
    """The design (stored or drawn) after checking/creating the run folder."""
    notes: list[str] = []
    if run_dir.exists() and not run_dir.is_dir():
        raise EstimationError(f"run folder {run_dir} exists and is not a folder")
    if resume:
        check_resumable(run_dir)
        path = run_dir / MANIFEST
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise EstimationError(f"--resume: {path} is not readable ({exc}); run without --resume") from None
        if old.get("fingerprint") != manifest["fingerprint"]:
            differs = [k for k in ("names", "ranges", "seed", "n_samples", "chunk_size")
                       if old.get(k) != manifest.get(k)] or ["log, track or vehicle"]
            raise EstimationError(f"--resume: the run in {run_dir} was made for a different request "
                                  f"({', '.join(differs)} differ); run without --resume to start again")
        try:
            design = np.load(run_dir / DESIGN, allow_pickle=False)
        except (OSError, ValueError):
            design = None
        if design is None or design.shape != (manifest["n_samples"], len(manifest["names"])):
            notes.append(f"{run_dir / DESIGN} missing or damaged: design drawn again from the seed")
            design = design_fn()
            atomic_write_bytes(run_dir / DESIGN, _npy_bytes(design))
        return design, notes
    run_dir.mkdir(parents=True, exist_ok=True)
    _clear_run(run_dir)
    design = design_fn()
    atomic_write_bytes(run_dir / DESIGN, _npy_bytes(design))
    atomic_write_text(run_dir / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    return design, notes


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(a, float))
    return buf.getvalue()


# ============================================================================ evaluation
def _evaluate_chunk(objective, names: Sequence[str], rows: np.ndarray, workers: int | None = None):
    params = {k: np.ascontiguousarray(rows[:, j]) for j, k in enumerate(names)}
    rmse, lap_time = objective.evaluate(params, workers=workers)
    return np.asarray(rmse, float), np.asarray(lap_time, float)


_WORKER_OBJECTIVE = None


def _init_worker(objective):
    global _WORKER_OBJECTIVE
    _WORKER_OBJECTIVE = objective


def _pool_task(names, rows):
    return _evaluate_chunk(_WORKER_OBJECTIVE, names, rows, workers=1)


def local_workers() -> int:
    """Processes for the local evaluation: one per core, at most two."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(2, cores))


def _run_local(objective, names, samples, bounds, todo, store, workers: int, tick=None) -> None:
    """Chunks over ``workers`` forked processes (each chunk one single-process qss_batch, costed
    in the worker, so only N costs travel back); in this process when one worker or no fork.
    ``tick()`` is called about every TICK_S while the workers run (the progress bar's clock: it
    may not have a thread of its own, since a fork needs this process to have one thread)."""
    todo = list(todo)
    if workers > 1 and len(todo) > 1 and threading.active_count() == 1:
        pool = None
        if "fork" in mp.get_all_start_methods():
            try:
                pool = cf.ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=mp.get_context("fork"),
                                              initializer=_init_worker, initargs=(objective,))
                futures = {pool.submit(_pool_task, names, samples[bounds[k][0]:bounds[k][1]]): k for k in todo}
            except (OSError, RuntimeError):   # no processes here: do it all ourselves
                if pool is not None:
                    pool.shutdown(wait=False, cancel_futures=True)
                pool = None
        if pool is not None:
            done: set[int] = set()
            try:
                pending, broken = set(futures), False
                while pending and not broken:
                    finished, pending = cf.wait(pending, timeout=TICK_S, return_when=cf.FIRST_COMPLETED)
                    for fut in finished:
                        try:
                            result = fut.result()
                        except BrokenProcessPool:
                            broken = True
                            break
                        store(futures[fut], *result)
                        done.add(futures[fut])
                    if tick is not None:
                        tick()
            except BaseException:          # a failure or an interrupt: stop the workers, keep what is stored
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True, cancel_futures=True)
            todo = [k for k in todo if k not in done]
    for k in todo:
        a, b = bounds[k]
        store(k, *_evaluate_chunk(objective, names, samples[a:b], workers=1))


def _dask_task(objective, names, rows):
    """One chunk inside a Dask worker: the cluster is the parallelism, so qss runs in one process."""
    return _evaluate_chunk(objective, names, rows, workers=1)


TICK_S = 0.5          # s between progress-bar refreshes while the workers run
BAR_DELAY_S = 1.0     # s before the bar shows: a short run stays quiet


def _progress_bar(total: int, initial: int, progress: bool | None, desc: str):
    if progress is None:
        progress = bool(getattr(sys.stderr, "isatty", lambda: False)())
    if not progress:
        return None

    class _Bar(tqdm):
        monitor_interval = 0   # no monitor thread: qss_batch forks only while this process has one thread

    # leave=True: the finished bar stays on the terminal as the record of the run's speed
    return _Bar(total=total, initial=initial, unit="lap", desc=desc, file=sys.stderr, dynamic_ncols=True,
                leave=True, delay=BAR_DELAY_S)


def _bar_tick(bar):
    """Redraw ``bar`` (its clock and rate) once it is past its delay, between chunk updates."""
    def tick():
        if bar.format_dict["elapsed"] >= BAR_DELAY_S:
            bar.refresh()
    return tick


def _dask_client(dask):
    """(client, owned): a distributed.Client for 'local', an address, or a given Client; ``owned`` is
    the LocalCluster we started, True for a client we opened to an address, False for the caller's."""
    try:
        import distributed
    except ImportError:
        raise EstimationError("--dask needs dask.distributed: pip install 'dask[distributed]'") from None
    if isinstance(dask, distributed.Client):
        return dask, False
    if not isinstance(dask, str) or not dask.strip():
        raise EstimationError(f"--dask must be 'local' or a scheduler address like tcp://host:8786 (got {dask!r})")

    logging.getLogger("distributed").setLevel(logging.ERROR)
    address = dask.strip()
    if address == "local":
        workers = max(1, min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                             else (os.cpu_count() or 1)))
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=logging.ERROR)
        return distributed.Client(cluster), cluster
    if "://" not in address:
        address = "tcp://" + address
    try:
        client = distributed.Client(address, timeout="5s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise EstimationError(f"--dask: cannot reach the Dask scheduler at {address} ({exc})") from None
    return client, True


def run_monte_carlo(objective, ranges: Mapping[str, tuple[float, float]], n: int, *, seed: int = 0,
                    chunk_size: int | None = None, run_dir: str | os.PathLike | None = None,
                    resume: bool = False, dask: Any = None, progress: bool | None = None,
                    on_chunk: Callable[[int], None] | None = None, design: np.ndarray | None = None,
                    workers: int | None = None) -> MonteCarloResult:
    """Cost ``n`` OLHS samples over ``ranges`` with ``objective.evaluate`` (see the module doc).

    ``on_chunk(k)`` is called after chunk k is stored (a test hook: raising there simulates a
    kill after that chunk).  ``design``: an (n, d) design to use instead of drawing one (its
    hash joins the fingerprint).  ``workers``: local processes (default: one per core, at most 2).
    """
    names = list(ranges)
    ranges = {k: (float(ranges[k][0]), float(ranges[k][1])) for k in names}
    n = int(n)
    if chunk_size is None:
        chunk_size = default_chunk(n)
    bounds = chunk_bounds(n, chunk_size)
    fp = _fingerprint(objective, names, ranges, seed, n, chunk_size)
    given = None
    if design is not None:
        given = np.array(design, float)
        if given.shape != (n, len(names)):
            raise EstimationError(f"the design has shape {given.shape}, expected {(n, len(names))}")
        fp = hashlib.sha256((fp + hashlib.sha256(given.tobytes()).hexdigest()).encode()).hexdigest()
    manifest = {"format": "lapsim estimate run", "version": FORMAT_VERSION, "fingerprint": fp,
                "seed": int(seed), "n_samples": n, "chunk_size": int(chunk_size), "names": names,
                "ranges": {k: list(v) for k, v in ranges.items()},
                "design": "latinized Owen-scrambled Sobol' (scipy.stats.qmc.Sobol ranks), "
                          "rng=numpy.random.default_rng(seed)", "n_chunks": len(bounds)}

    def design_fn():
        return given.copy() if given is not None else olhs_design(ranges, n, seed)

    notes: list[str] = []
    folder = Path(run_dir) if run_dir is not None else None
    if folder is not None:
        try:
            samples, notes = _prepare_run_dir(folder, manifest, design_fn, resume)
        except OSError as exc:
            raise _run_dir_error(folder, exc) from None
    else:
        if resume:
            raise EstimationError("resume needs a run folder")
        samples = design_fn()

    rmse = np.full(n, np.nan)
    lap_time = np.full(n, np.nan)
    todo: list[int] = []
    loaded = 0
    for k, (a, b) in enumerate(bounds):
        got = _read_chunk(folder / CHUNK_PATTERN.format(k), a, b, fp) if (folder is not None and resume) else None
        if got is None:
            todo.append(k)
        else:
            rmse[a:b], lap_time[a:b] = got
            loaded += 1

    bar = _progress_bar(n, n - sum(bounds[k][1] - bounds[k][0] for k in todo), progress, "Monte Carlo")

    def store(k, r, t):
        a, b = bounds[k]
        rmse[a:b], lap_time[a:b] = r, t
        if folder is not None:
            try:
                _write_chunk(folder, k, a, b, r, t, fp)
            except OSError as exc:
                raise _run_dir_error(folder, exc) from None
        if bar is not None:
            bar.update(b - a)
        if on_chunk is not None:
            on_chunk(k)

    try:
        if dask is None or dask is False:
            _run_local(objective, names, samples, bounds, todo, store, local_workers() if workers is None else workers,
                       tick=_bar_tick(bar) if bar is not None else None)
        elif todo:
            _run_dask(objective, names, samples, bounds, todo, dask, store, fp)
    finally:
        if bar is not None:
            bar.close()
    return MonteCarloResult(names=names, ranges=ranges, samples=samples, rmse=rmse, lap_time=lap_time,
                            seed=int(seed), chunk_size=int(chunk_size), run_dir=folder,
                            chunks_computed=len(todo), chunks_loaded=loaded, notes=notes)


def _run_dir_error(folder: Path, exc: OSError) -> EstimationError:
    where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(folder) else ""
    return EstimationError(f"run folder {folder}: cannot write{where}: {exc.strerror or exc}; "
                           f"give a writable --run-dir")


def _run_dask(objective, names, design, bounds, todo, dask, store, fp) -> None:
    client, owned = _dask_client(dask)      # first: it turns a missing dask.distributed into one line
    from distributed import as_completed

    try:
        remote = client.scatter(objective, broadcast=True)
        futures = {}
        for k in todo:
            a, b = bounds[k]
            fut = client.submit(_dask_task, remote, names, design[a:b], key=f"lapsim-mc-{fp[:12]}-{k}")
            futures[fut] = k
        for fut in as_completed(list(futures)):
            try:
                r, t = fut.result()
            except EstimationError:
                raise
            except Exception as exc:
                if type(exc).__module__.startswith("lapsim") or isinstance(exc, (ArithmeticError, AssertionError)):
                    raise      # lapsim's own errors (one line) and bugs keep their type
                # the cluster's trouble: a worker without lapsim, a killed worker, a lost connection
                raise EstimationError(f"--dask: chunk {futures[fut]} failed on the cluster: "
                                      f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
            store(futures[fut], r, t)
    finally:
        if owned is not False:
            client.close()
        if owned not in (True, False):
            owned.close()


# ============================================================================ Fig. 6 estimates
def default_bins(n: int) -> int:
    """Bins of the lower boundary: about 6 samples per bin and per 1-D stratum, 8 to 40."""
    return int(min(40, max(8, round(math.sqrt(n) / 2.5))))


def lower_boundary(values, cost, lo: float, hi: float, bins: int | None = None):
    """(bin centres, minimum cost per bin (nan when empty), count per bin) over [lo, hi]."""
    x = np.asarray(values, float)
    c = np.asarray(cost, float)
    ok = np.isfinite(x) & np.isfinite(c)
    x, c = x[ok], c[ok]
    bins = bins or default_bins(x.size)
    edges = np.linspace(lo, hi, bins + 1)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    boundary = np.full(bins, np.inf)
    np.minimum.at(boundary, idx, c)
    counts = np.bincount(idx, minlength=bins)
    boundary[counts == 0] = np.nan
    return 0.5 * (edges[1:] + edges[:-1]), boundary, counts


def boundary_minimum(centres, boundary) -> float:
    """Location of the lower boundary's minimum, refined by a parabola through its neighbours."""
    b = np.asarray(boundary, float)
    if not np.isfinite(b).any():
        return math.nan
    i = int(np.nanargmin(b))
    x = np.asarray(centres, float)
    if 0 < i < b.size - 1 and np.isfinite(b[i - 1]) and np.isfinite(b[i + 1]):
        y0, y1, y2 = b[i - 1], b[i], b[i + 1]
        curv = y0 - 2 * y1 + y2
        if curv > 0:
            h = x[i + 1] - x[i]
            return float(x[i] + 0.5 * h * (y0 - y2) / curv)   # vertex, within one bin of x[i]
    return float(x[i])


def density_estimate(values, cost, fraction: float = 0.05) -> tuple[float, float, float]:
    """(median, 25 %, 75 %) of a parameter over the best ``fraction`` of the samples."""
    x = np.asarray(values, float)
    c = np.asarray(cost, float)
    ok = np.isfinite(x) & np.isfinite(c)
    x, c = x[ok], c[ok]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    k = max(3, int(round(fraction * x.size)))
    best = x[np.argsort(c, kind="stable")[:k]]
    q25, q50, q75 = np.percentile(best, [25, 50, 75])
    return float(q50), float(q25), float(q75)
