"""Batch fitting of many scans: ``csgfit batch IN_DIR -o OUT_DIR [--workers N] [--engine local|dask]``.

* ``local`` (default): a process pool on this machine; no extra dependency.
* ``dask``: dask.distributed (optional extra ``pip install csgfit[dask]``). Without ``--scheduler`` it starts a
  LocalCluster of ``workers`` processes; with ``--scheduler tcp://host:8786`` the same code runs on a cluster.
  Dask was picked over Ray because it is pure Python, pip-installs in seconds, runs a local cluster
  in-process for tests and needs no daemon or object store; Ray's wheels are ~10x larger and it starts its
  own runtime, which buys nothing for a map over independent files.

Each scan ``IN_DIR/<name>.<ext>`` gives ``OUT_DIR/<name>/tree.json`` (+ ``mesh.stl``). A scan whose
``tree.json`` already exists is skipped, so re-running resumes a batch. A failing scan is recorded in
``OUT_DIR/batch_report.json`` with its one-line error and does not stop the others.
"""
from __future__ import annotations

import json
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ._atomic import atomic_write_text
from .exceptions import ConfigError, CsgfitError, InputFileError

SCAN_EXTENSIONS = (".ply", ".pcd", ".xyz", ".xyzn", ".pts", ".npy")
ENGINES = ("local", "dask")


@dataclass(frozen=True)
class ScanResult:
    name: str
    status: str                  # "ok", "skipped", "failed"
    seconds: float = 0.0
    n_primitives: int | None = None
    cd: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class BatchReport:
    results: tuple[ScanResult, ...]
    seconds: float
    engine: str
    workers: int
    counts: dict = field(default_factory=dict)

    @property
    def failed(self) -> list[ScanResult]:
        return [r for r in self.results if r.status == "failed"]


def find_scans(in_dir: str | Path) -> list[Path]:
    """Scan files directly inside ``in_dir`` (sorted, deterministic)."""
    in_dir = Path(in_dir)
    if not in_dir.is_dir():
        raise InputFileError(f"batch input folder not found: '{in_dir}'")
    scans = sorted(p for p in in_dir.iterdir() if p.is_file() and p.suffix.lower() in SCAN_EXTENSIONS)
    if not scans:
        raise InputFileError(f"no scans ({', '.join(SCAN_EXTENSIONS)}) in '{in_dir}'")
    return scans


def fit_batch(in_dir: str | Path, out_dir: str | Path, *, workers: int = 2, engine: str = "local",
              pipeline: str = "default", seed: int = 0, threads: int = 1, scheduler: str | None = None,
              mesh: bool = True, progress: bool = True) -> BatchReport:
    """Fit every scan of ``in_dir``; write per-scan outputs and ``batch_report.json``. See the module doc."""
    if engine not in ENGINES:
        raise ConfigError(f"unknown batch engine '{engine}'; choose one of: {', '.join(ENGINES)}")
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scans = find_scans(in_dir)
    todo, results = [], []
    for s in scans:
        if (out_dir / s.stem / "tree.json").is_file():
            results.append(ScanResult(s.stem, "skipped"))
        else:
            todo.append(s)
    jobs = [(str(s), str(out_dir / s.stem), pipeline, seed, threads, mesh) for s in todo]
    runner = _run_local if engine == "local" else _run_dask
    results += runner(jobs, workers, scheduler, progress)
    results.sort(key=lambda r: r.name)
    counts = {k: sum(r.status == k for r in results) for k in ("ok", "skipped", "failed")}
    report = BatchReport(tuple(results), time.perf_counter() - t0, engine, workers, counts)
    atomic_write_text(out_dir / "batch_report.json", json.dumps(
        {"engine": engine, "workers": workers, "seconds": report.seconds, "counts": counts,
         "pipeline": pipeline, "seed": seed, "results": [asdict(r) for r in results]}, indent=1) + "\n")
    return report


def fit_one(scan: str, out: str, pipeline: str, seed: int, threads: int, mesh: bool) -> ScanResult:
    """Fit one scan and write its outputs; never raises (errors become a failed ScanResult)."""
    name = Path(scan).stem
    t = time.perf_counter()
    try:
        from .api import fit_primitives

        fit = fit_primitives(scan, pipeline=pipeline, seed=seed, threads=threads)
        Path(out).mkdir(parents=True, exist_ok=True)
        if mesh:
            from .exchange.export import export_mesh

            export_mesh(fit.to_mesh(), Path(out) / "mesh.stl")
        fit.save(Path(out) / "tree.json")  # last: its presence marks the scan as done
        m = fit.metrics
        return ScanResult(name, "ok", time.perf_counter() - t, n_primitives=len(fit.primitives),
                          cd=_metric(m, "cd"))
    except CsgfitError as exc:
        return ScanResult(name, "failed", time.perf_counter() - t, error=str(exc))
    except Exception as exc:  # noqa: BLE001 - a batch must survive any single-scan failure
        last = traceback.extract_tb(exc.__traceback__)[-1]
        return ScanResult(name, "failed", time.perf_counter() - t,
                          error=f"{type(exc).__name__}: {exc} ({Path(last.filename).name}:{last.lineno})")


def _metric(m, key):
    v = m.get(key) if isinstance(m, dict) else getattr(m, key, None)
    return None if v is None else float(v)


def _progress(total: int, enabled: bool):
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    prog = Progress(TextColumn("batch"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                    TimeRemainingColumn(), disable=not enabled)
    return prog, prog.add_task("batch", total=total)


def _run_local(jobs, workers, scheduler, progress) -> list[ScanResult]:
    if not jobs:
        return []
    prog, task = _progress(len(jobs), progress)
    out = []
    with prog:
        if workers <= 1:
            for j in jobs:
                out.append(fit_one(*j))
                prog.advance(task)
            return out
        with ProcessPoolExecutor(max_workers=workers) as ex:
            futs = [ex.submit(fit_one, *j) for j in jobs]
            for f in as_completed(futs):
                out.append(f.result())
                prog.advance(task)
    return out


def _run_dask(jobs, workers, scheduler, progress) -> list[ScanResult]:
    try:
        from dask.distributed import Client, LocalCluster, as_completed as dask_completed
    except ImportError as exc:
        raise ConfigError("engine 'dask' needs the optional extra: pip install 'csgfit[dask]'") from exc
    if not jobs:
        return []
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    prog, task = _progress(len(jobs), progress)
    out = []
    try:
        with prog:
            futs = [client.submit(fit_one, *j, pure=False) for j in jobs]
            for f in dask_completed(futs):
                out.append(f.result())
                prog.advance(task)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return out
