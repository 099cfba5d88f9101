"""The ``csgfit`` command line (typer + rich).

    csgfit SCAN -o tree.json [--mesh out.stl|ply|obj|glb] [--scad out.scad] [--py part.py] [--png out.png]
                             [--report out.html] [--pipeline NAME] [--seed N] [--threads N] [-v | -q]
    csgfit mesh tree.json -o out.stl
    csgfit make-scenes --n 50 --seed 0 --out DIR

Fitting a scan is the default command (``csgfit fit SCAN ...`` works too). Errors print one red line on
stderr and exit with the error's ``exit_code`` (see :mod:`csgfit.exceptions`; 130 for Ctrl-C); ``-v``
adds the traceback. Outputs are written only after everything succeeded, each atomically. As the console
script, a Ctrl-C at any moment is one line "error: interrupted" and exit 130, with no output written unless
it came after all of them were in place (see :func:`main`).
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from importlib.machinery import ExtensionFileLoader
from pathlib import Path
from typing import Callable, Optional


def _exit_interrupted(signum=None, frame=None):
    """SIGINT while the ``csgfit`` program starts (before :func:`main` takes over) or once its run is over:
    nothing is half written at those moments, so it leaves at once with one line and exit status 130."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    with contextlib.suppress(OSError):
        os.write(2, b"error: interrupted\n")
    os._exit(130)


def _is_the_program() -> bool:
    """This process is ``csgfit`` itself: its console script, or ``python -m csgfit.cli``."""
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return __name__ == "__main__" or name in ("csgfit", "csgfit.exe", "csgfit-script.py", "csgfit-script.pyw")


# Taken before the slow imports below: a Ctrl-C during start-up is one line and exit 130, not a traceback.
# A host program that imports this module keeps its own SIGINT handling.
if (_is_the_program() and threading.current_thread() is threading.main_thread()
        and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
    signal.signal(signal.SIGINT, _exit_interrupted)

if _is_the_program():  # the csgfit program itself, never a host that imports this module
    from ._open3d_import import defer_plotly_viewer

    defer_plotly_viewer()  # open3d without its plotly / dash viewer: see csgfit._open3d_import

import typer  # noqa: E402  (after the handler above)

__all__ = ["app", "main"]

_HELP = """Fit a CSG tree of supershape primitives to a 3D scan.

\b
  csgfit SCAN -o tree.json [--mesh out.stl] [--scad out.scad] [--png out.png]
                           [--report out.html] [--pipeline NAME] [--seed N] [--threads N] [-v|-q]
  csgfit mesh tree.json -o out.stl
  csgfit make-scenes --n 50 --seed 0 --out DIR [--scanner top4_noisy]

Fitting is the default command: `csgfit SCAN ...` is `csgfit fit SCAN ...` (see `csgfit fit --help`).
Exit codes: 0 ok, 2 input file / usage, 3 invalid cloud, 4 parameter, 5 output, 6 pipeline,
7 tree.json format, 8 empty cloud, 9 the result is a fallback (with --strict), 130 interrupted.
"""

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None, help=_HELP,
                  context_settings={"help_option_names": ["-h", "--help"]})

_SUBCOMMANDS = ("fit", "mesh", "make-scenes", "batch")


@dataclass(eq=False)
class _Run:
    """One ``csgfit`` invocation: ``-v`` and what became of Ctrl-C. :func:`main` creates it and hands it to
    the commands as typer's ``ctx.obj``.

    As the console script, :meth:`on_sigint` is the SIGINT handler. A Ctrl-C always sets ``interrupted``. It
    raises KeyboardInterrupt only inside a command body (``live``), where every output is still a temporary
    file that the unwinding removes, and never while something is :meth:`held` (a native module
    initialising, the outputs being moved into place). Everywhere else, and whenever a library swallowed
    the KeyboardInterrupt, the flag decides instead: it is checked before any output is moved into place
    and before the exit status is chosen.
    """

    verbose: bool = False
    interrupted: bool = False
    live: bool = False
    holds: int = 0

    def on_sigint(self, signum, frame) -> None:
        self.interrupted = True
        if self.live and not self.holds:
            raise KeyboardInterrupt

    def check(self) -> None:
        """Raise KeyboardInterrupt if Ctrl-C was pressed, whatever became of its first KeyboardInterrupt."""
        if self.interrupted:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def held(self):
        """A Ctrl-C inside the block is answered when it ends (signal handlers run in the main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        self.holds += 1
        try:
            yield
        finally:
            self.holds -= 1
        if self.live and not self.holds:
            self.check()


class _HeldExtensionLoader(ExtensionFileLoader):
    """Initialises a native extension module with Ctrl-C held. A KeyboardInterrupt raised inside the Python
    callbacks of a module's initialisation is lost or worse: manifold3d's (nanobind) discards it, and the run
    went on to exit 0 with every output written, or dies in std::terminate (SIGABRT) or a SIGSEGV; open3d's
    (pybind11) turns it into "ImportError: initialization failed" and leaves a half set-up module whose
    finalisers change the exit status."""

    def __init__(self, name, path, run: _Run):
        super().__init__(name, path)
        self._run = run

    def create_module(self, spec):
        with self._run.held():
            return super().create_module(spec)

    def exec_module(self, module):
        with self._run.held():
            super().exec_module(module)


class _NativeInitGuard:
    """``sys.meta_path`` entry (console script only): the spec the other finders give, native extension
    modules loaded by :class:`_HeldExtensionLoader`."""

    def __init__(self, run: _Run):
        self.run = run

    def find_spec(self, fullname, path=None, target=None):
        for finder in list(sys.meta_path):
            find = getattr(finder, "find_spec", None)
            if finder is self or find is None:
                continue
            spec = find(fullname, path, target)
            if spec is not None:
                break
        else:
            return None
        if type(spec.loader) is ExtensionFileLoader:
            spec.loader = _HeldExtensionLoader(spec.loader.name, spec.loader.path, self.run)
        return spec


def _run_of(ctx: typer.Context, verbose: bool) -> _Run:
    run = ctx.ensure_object(_Run)  # main() passes one; typer's test runner and other callers get a fresh one
    run.verbose = verbose
    return run


@app.command("fit")
def fit_command(
    ctx: typer.Context,
    scan: Path = typer.Argument(..., help="Scan file (.ply, .pcd, .xyz, .npy ...)", show_default=False),
    output: Path = typer.Option(..., "-o", "--output", help="tree.json to write", show_default=False),
    mesh: Optional[Path] = typer.Option(None, "--mesh", help="also write the solid (.stl, .ply, .obj, .glb, .off)"),
    scad: Optional[Path] = typer.Option(None, "--scad", help="also write an OpenSCAD program"),
    step: Optional[Path] = typer.Option(None, "--step", help="also write a STEP file of exact solids (.step)"),
    script: Optional[Path] = typer.Option(None, "--py", help="also write a build123d script that rebuilds the "
                                          "solid, dimensions and patterns in variables (.py)"),
    png: Optional[Path] = typer.Option(None, "--png", help="also render scan + fit views (.png)"),
    report: Optional[Path] = typer.Option(None, "--report", help="also write an HTML report: verdict, pictures, "
                                          "tree, metrics (.html)"),
    report_timings: bool = typer.Option(False, "--report-timings", help="with --report: include the stage "
                                        "timings (the page then differs between runs)"),
    pipeline: str = typer.Option("default", "--pipeline", "-p", help="pipeline name or YAML path"),
    seed: int = typer.Option(0, "--seed", min=0, help="random seed (same seed, same tree.json)"),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="limit compute threads"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="stage details and tracebacks"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="print errors only"),
    strict: bool = typer.Option(False, "--strict", help="exit 9 when the result is a fallback (e.g. the convex "
                                "hull), not a fitted tree"),
    snap: Optional[bool] = typer.Option(None, "--snap/--no-snap", help="design intent: parallel / coaxial axes, "
                                        "equal radii, dimensions on a grid, each only where it costs less than "
                                        "the scan's noise (default: the pipeline's assemble.snap, on)"),
    time_budget: Optional[float] = typer.Option(None, "--time-budget", min=0.0, help="seconds the fit may take; "
                                                "when they run out, the best checked tree so far (default: the "
                                                "pipeline's output.time_budget, 20 s; 0: no limit)"),
) -> None:
    """Fit a scan and write tree.json (and optional mesh / OpenSCAD / PNG / HTML report outputs)."""
    run = _run_of(ctx, verbose)
    _guard(run, lambda: _fit(run, scan, output, mesh, scad, png, pipeline, seed, threads, verbose, quiet,
                             strict, step, report, report_timings, snap=snap, time_budget=time_budget,
                             script=script))


@app.command("mesh")
def mesh_command(
    ctx: typer.Context,
    tree: Path = typer.Argument(..., help="tree.json written by csgfit", show_default=False),
    output: Path = typer.Option(..., "-o", "--output", help="mesh file (.stl, .ply, .obj, .glb, .off)",
                                show_default=False),
    resolution: Optional[str] = typer.Option(None, "--resolution",
                                             help="N_THETA,N_PHI per primitive (default: the tree's pipeline)"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="tracebacks on errors"),
) -> None:
    """Re-mesh a tree.json (the same mesh as the run that wrote it)."""
    run = _run_of(ctx, verbose)
    _guard(run, lambda: _mesh(tree, output, resolution))


@app.command("make-scenes")
def make_scenes_command(
    ctx: typer.Context,
    n: int = typer.Option(50, "--n", min=0, help="number of scenes"),
    seed: int = typer.Option(0, "--seed", min=0, help="seed of the scene seeds"),
    out: Path = typer.Option(..., "--out", help="output folder", show_default=False),
    n_points: int = typer.Option(20000, "--n-points", min=10, help="scan points per scene"),
    noise: float = typer.Option(0.0, "--noise", min=0.0, help="noise sigma as a fraction of the diagonal"),
    outliers: float = typer.Option(0.0, "--outliers", min=0.0, max=1.0, help="fraction of outliers"),
    random_pose: bool = typer.Option(False, "--random-pose", help="random rotation/translation per part"),
    scanner: Optional[str] = typer.Option(None, "--scanner", help="scan with the virtual scanner instead of "
                                          "area-uniform sampling: full_clean, full_noisy or top4_noisy "
                                          "(xyz only, random pose, mm; see csgfit.synthetic.scanner)"),
    diag_mm: Optional[float] = typer.Option(None, "--diag-mm", min=1e-6, help="with --scanner: scale each part "
                                            "to this diagonal in mm"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bar"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="tracebacks on errors"),
) -> None:
    """Write synthetic parts (scan.ply, mesh.ply, tree.json per scene) for tests and benchmarks."""
    run = _run_of(ctx, verbose)

    def body():
        from .exceptions import ParameterError
        from .synthetic.scenes import scanner_preset, write_scenes

        if scanner is None:
            if diag_mm is not None:
                raise ParameterError("--diag-mm needs --scanner")
            kwargs = {"noise": noise, "outliers": outliers}
        else:
            if noise or outliers:
                raise ParameterError("--noise / --outliers describe area-uniform scans; the scanner presets "
                                     "set their own corruption")
            overrides = {"points": n_points} if diag_mm is None else {"points": n_points, "diag_mm": diag_mm}
            kwargs = {"scanner": scanner_preset(scanner, **overrides)}
        out.mkdir(parents=True, exist_ok=True)
        folders = write_scenes(n, seed, out, n_points=n_points, random_pose=random_pose, progress=not quiet,
                               **kwargs)
        if not quiet:
            _console().print(f"wrote {len(folders)} scenes to {out}")
    _guard(run, body)


@app.command("batch")
def batch_command(
    ctx: typer.Context,
    in_dir: Path = typer.Argument(..., help="folder of scans (.ply .pcd .xyz .xyzn .pts .npy)", show_default=False),
    out: Path = typer.Option(..., "-o", "--out", help="output folder: OUT/<name>/tree.json + mesh.stl",
                             show_default=False),
    workers: int = typer.Option(2, "--workers", min=1, help="parallel fits"),
    engine: str = typer.Option("local", "--engine", help="local (process pool) or dask"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="dask scheduler address (cluster)"),
    pipeline: str = typer.Option("default", "--pipeline", help="pipeline name or YAML path"),
    seed: int = typer.Option(0, "--seed", min=0, help="random seed"),
    threads: int = typer.Option(1, "--threads", min=1, help="threads per fit"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bar"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="tracebacks on errors"),
) -> None:
    """Fit every scan of a folder; failures are reported and do not stop the batch; re-runs skip done scans."""
    run = _run_of(ctx, verbose)

    def body():
        from .batch import fit_batch

        rep = fit_batch(in_dir, out, workers=workers, engine=engine, pipeline=pipeline, seed=seed,
                        threads=threads, scheduler=scheduler, progress=not quiet)
        if not quiet:
            c = rep.counts
            _console(stderr=False).print(f"{c['ok']} fitted, {c['skipped']} skipped, {c['failed']} failed "
                                         f"in {rep.seconds:.1f} s; report: {out / 'batch_report.json'}")
        for r in rep.failed:
            _console().print(f"[red]failed:[/red] {r.name}: {r.error}")
        if rep.failed:
            raise typer.Exit(1)
    _guard(run, body)


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; ``csgfit SCAN ...`` is routed to the ``fit`` command.

    As the console script (``argv`` None) it owns SIGINT, so a Ctrl-C at any moment ends the run with one
    line "error: interrupted" and exit status 130, leaving no output file unless the Ctrl-C came after all of
    them had been moved into place (see :class:`_Run`). Called with ``argv`` it leaves signals alone.
    """
    run = _Run()
    previous = signal.getsignal(signal.SIGINT)
    console = (argv is None and threading.current_thread() is threading.main_thread()
               and previous in (signal.default_int_handler, _exit_interrupted))
    guard = None
    try:
        if console:
            signal.signal(signal.SIGINT, run.on_sigint)
            guard = _NativeInitGuard(run)
            sys.meta_path.insert(0, guard)
        args = list(sys.argv[1:] if argv is None else argv)
        code = _invoke(args, run)
    except KeyboardInterrupt:  # only from a host program's own handler, outside a command body
        run.interrupted, code = True, 1  # reported below
    finally:
        if guard is not None:
            with contextlib.suppress(ValueError):
                sys.meta_path.remove(guard)
    if console:  # the run is over: from here on a Ctrl-C has nothing to clean up
        signal.signal(signal.SIGINT, _exit_interrupted if _is_the_program() else previous)
    if run.interrupted and code != 130:  # swallowed by a library, or pressed outside a command body
        _console().print("[red]error:[/red] interrupted", highlight=False)
        code = 130
    if code == 130 and console:
        # A Ctrl-C can leave a library's threads or native state half way (open3d's half-initialised pybind
        # module turned exit(130) into 1); our outputs are already cleaned up: leave now.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    if console and _is_the_program():
        # every output is written and renamed into place: skip the interpreter's teardown of torch, open3d
        # and the other extension modules, which is slow and has nothing of ours left to clean up
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _invoke(args: list[str], run: _Run) -> int:
    if args and args[0] not in _SUBCOMMANDS and args[0] not in ("-h", "--help"):
        args = ["fit", *args]
    try:
        app(args=args, prog_name="csgfit", standalone_mode=True, obj=run)
    except SystemExit as exc:
        code = exc.code
        return int(code) if isinstance(code, int) else (0 if code is None else 1)
    return 0


# ------------------------------------------------------------------------------------------------
# commands
# ------------------------------------------------------------------------------------------------
def _fit(run, scan, output, mesh, scad, png, pipeline, seed, threads, verbose, quiet, strict=False, step=None,
         report=None, report_timings=False, snap=None, time_budget=None, script=None):
    """The ``fit`` command's body: check the outputs, fit, write every output, summarise."""
    from .exceptions import FallbackError, ParameterError

    if report_timings and report is None:
        raise ParameterError("--report-timings needs --report")
    _check_outputs(output, mesh=mesh, scad=scad, png=png, step=step, report=report, script=script)
    t0 = time.perf_counter()
    fit, notes = _fit_and_warn(scan, pipeline=pipeline, seed=seed, threads=threads, quiet=quiet, snap=snap,
                               time_budget=time_budget)
    writers = _writers(fit, scan, output, mesh=mesh, scad=scad, png=png, step=step, report=report,
                       notes=notes, report_timings=report_timings, script=script)
    _write_and_warn(run, writers)
    if not quiet:
        _summary(fit, time.perf_counter() - t0, verbose)
    if strict and fit.metrics.get("fallback"):
        raise FallbackError(f"the result is a fallback ({fit.metrics['fallback']}), not a fitted tree; its "
                            f"outputs were written (--strict)")


def _check_outputs(output, *, mesh, scad, png, step, report, script=None) -> None:
    """Every output path writable, none named twice and each of a format we write: fail before minutes of work."""
    from ._atomic import check_output_path
    from .exceptions import OutputError

    outputs = [(output, "tree")] + [(p, kind) for p, kind in ((mesh, "mesh"), (scad, "scad"), (png, "png"),
                                                             (step, "step"), (report, "report"),
                                                             (script, "script")) if p is not None]
    dests = [check_output_path(p) for p, _ in outputs]
    if len(set(dests)) != len(dests):
        raise OutputError("two outputs name the same file; give each output its own path")
    if mesh is not None:
        from .exchange.export import MESH_FORMATS

        _check_extension(mesh, "mesh", MESH_FORMATS)
    if step is not None:
        from .exchange.step import STEP_EXTENSIONS

        _check_extension(step, "STEP", STEP_EXTENSIONS)
    if report is not None:
        from .report.html import REPORT_EXTENSIONS

        _check_extension(report, "report", REPORT_EXTENSIONS)
    if script is not None:
        from .exchange.script import SCRIPT_EXTENSIONS

        _check_extension(script, "build123d script", SCRIPT_EXTENSIONS)


def _check_extension(path: Path, what: str, extensions) -> None:
    """OutputError unless ``path`` ends in one of ``extensions`` (case-insensitive)."""
    from .exceptions import OutputError

    if path.suffix.lower() not in extensions:
        raise OutputError(f"unsupported {what} extension {path.suffix or '(none)'!r} for {str(path)!r}; "
                          f"expected one of {', '.join(extensions)}")


def _fit_and_warn(scan, *, pipeline, seed, threads, quiet, snap, time_budget=None):
    """Fit the scan with a line per stage (unless ``quiet``); each distinct FitWarning is printed as one yellow
    line, any other warning goes back to Python's own handling. Returns (CSGFit, the FitWarning messages)."""
    import warnings

    from .api import fit_primitives
    from .exceptions import FitWarning

    console = _console()

    def progress(section, key, index, total, seconds):
        if quiet:
            return
        if seconds is None:
            console.print(f"[dim][{index + 1}/{total}] {section} ({key}) ...[/dim]")
        else:
            console.print(f"[green]\u2713[/green] {section} ({key}) {seconds:.2f} s")

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FitWarning)
        fit = fit_primitives(str(scan), pipeline=pipeline, seed=seed, threads=threads, progress=progress,
                             time_budget=time_budget, **({} if snap is None else {"assemble.snap": snap}))
    notes: list[str] = []
    for w in caught:  # anything else goes back to Python's own handling
        if not issubclass(w.category, FitWarning):
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        elif str(w.message) not in notes:  # one line per cause: a regressor failing on several clusters
            notes.append(str(w.message))
            _console().print(f"[yellow]warning: {w.message}[/yellow]", markup=True, highlight=False)
    return fit, notes


def _writers(fit, scan, output, *, mesh, scad, png, step, report, notes, report_timings, script=None):
    """(path, write(tmp path)) of every output asked for, the tree first."""
    writers: list[tuple[Path, Callable[[str], object]]] = [(output, fit.save)]
    if mesh is not None:
        from .exchange.export import export_mesh

        solid = fit.to_mesh()
        writers.append((mesh, lambda tmp: export_mesh(solid, tmp)))
    if scad is not None:
        from .exchange.export import export_scad

        writers.append((scad, lambda tmp: export_scad(fit.tree, tmp)))
    if step is not None:
        writers.append((step, lambda tmp: fit.to_step(tmp)))
    if script is not None:
        from .exchange.script import export_script

        writers.append((script, lambda tmp: export_script(fit.tree, tmp, stem=script.stem,
                                                          fit_volume=float(fit.to_mesh().volume))))
    if png is not None:
        from .report.render import render_fit

        pts = fit.scan_points
        writers.append((png, lambda tmp: render_fit(pts, fit.to_mesh(), tmp, title=os.path.basename(str(scan)))))
    if report is not None:
        writers.append((report, lambda tmp: fit.to_report(tmp, warnings=notes, timings=report_timings)))
    return writers


def _write_and_warn(run: _Run, writers) -> None:
    """Write every output (:func:`_write_all`); an ExportWarning is printed as one yellow line, any other
    warning goes back to Python's own handling."""
    import warnings

    from .exceptions import ExportWarning

    with warnings.catch_warnings(record=True) as written:
        warnings.simplefilter("always", ExportWarning)
        _write_all(run, writers)
    for w in written:
        if issubclass(w.category, ExportWarning):
            _console().print(f"[yellow]warning: {w.message}[/yellow]", markup=True, highlight=False)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)


def _mesh(tree, output, resolution):
    from .csg.serialize import read_tree_json
    from .exceptions import ParameterError
    from .exchange.export import export_mesh

    doc = read_tree_json(tree)
    if resolution:
        try:
            n_theta, n_phi = (int(v) for v in resolution.split(","))
        except ValueError:
            raise ParameterError(f"--resolution must be N_THETA,N_PHI, got {resolution!r}") from None
    else:
        n_theta, n_phi = (dict(doc.pipeline_config).get("output", {}) or {}).get("mesh_resolution", [128, 64])
    export_mesh(doc.tree, output, n_theta=int(n_theta), n_phi=int(n_phi))


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def _write_all(run: _Run, writers) -> None:
    """All outputs or none: each ``write(tmp)`` fills a temporary file beside its destination
    (:func:`csgfit._atomic.atomic_save`, one nested in the other's writer), and none is moved into place
    before every one is written. On any failure, or a Ctrl-C before the moves, every temporary file is
    removed and the destinations are untouched; the moves themselves go through with Ctrl-C held."""
    from ._atomic import atomic_save

    held = contextlib.ExitStack()

    def save(i: int) -> None:
        dest, write = writers[i]

        def writer(tmp: str):
            result = write(tmp)
            if result is False or not os.path.isfile(tmp):
                return result  # atomic_save reports it before anything was moved
            if i + 1 < len(writers):
                save(i + 1)
            else:
                run.check()  # a Ctrl-C whose KeyboardInterrupt a library swallowed: nothing moved yet
                held.enter_context(run.held())  # the moves, innermost first, as one step
            return result

        atomic_save(dest, writer)

    with held:
        save(0)


def _summary(fit, seconds, verbose):
    from rich.table import Table

    m = fit.metrics
    table = Table(title="csgfit", show_header=True, header_style="bold")
    # cd: the guard's distance (over the fitted surface that faces a direction the scan saw, so a part
    # scanned from one side is not charged for closing its back); seen: that surface's share
    for col in ("primitives", "cd", "seen", "coverage", "verdict", "seconds"):
        table.add_column(col, justify="right")
    cov, seen = m.get("coverage"), m.get("seen")
    cd = m.get("cd_seen") if m.get("cd_seen") is not None else m.get("cd")
    verdict = m.get("verdict") or ("fallback" if m.get("fallback") else "poor")
    colour = {"good": "green", "partial": "cyan", "poor": "yellow", "fallback": "red"}.get(verdict, "yellow")
    prims = f"hull ({m.get('n_prims')} planes)" if m.get("fallback") == "convex_hull" else str(m.get("n_prims"))
    table.add_row(prims, _num(cd), "-" if seen is None else f"{seen:.2f}",
                  "-" if cov is None else f"{cov:.3f}", f"[{colour}]{verdict}[/{colour}]", f"{seconds:.1f}")
    console = _console(stderr=False)
    console.print(table)
    if verdict == "poor":
        from .assemble.completion import completion_reasons
        from .assemble.guard import poor_reasons

        for why in (completion_reasons(m["completion"], m.get("scan_to_fit")) if m.get("completion")
                    else poor_reasons(m)):
            console.print(f"poor: {why}", highlight=False)
    done = m.get("completion")
    if done:  # a one-sided capture completed by one primitive (csgfit.api._completed)
        console.print(f"one-sided capture completed as a {done['kind']} explaining {100 * done['explained']:.0f} % "
                      f"of the points; assumed: {'; '.join(done['assumptions']) or 'nothing'}", highlight=False)
    for p in m.get("patterns") or []:  # repeated features written as one pattern (csgfit.assemble.patterns)
        console.print(f"pattern: {p['description']}", highlight=False)
    tries = m.get("attempts") or []
    if tries:  # a poor first fit was run again with other seeds (csgfit.api._best_of_seeds)
        kept = next((t for t in tries if t.get("kept")), tries[0])
        same = sum("fits_of" in t for t in tries)
        others = (f"{len(tries) - 1} other seed{'s' if len(tries) != 2 else ''} tried"
                  + (f" ({same} segmented as an earlier one: its shapes assembled anew)" if same else "")
                  if len(tries) > 1 else "no other seed tried (the time budget held no whole try)")
        console.print(f"the first fit was {tries[0]['verdict']}: {others}, kept seed {kept['seed']} "
                      f"(cd {_num(kept['cd_seen'])} against {_num(tries[0]['cd_seen'])})", highlight=False)
    if verbose:
        console.print("stages: " + ", ".join(f"{k} {v:.2f} s" for k, v in fit.timings.items()))
        console.print(f"tree: {fit.tree.expression()}")


def _num(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def _guard(run: _Run, fn: Callable[[], None]) -> None:
    """Run a command body, the one place where a Ctrl-C raises KeyboardInterrupt; typed errors -> one red
    line on stderr + their exit code."""
    from .exceptions import CsgfitError

    try:
        run.live = True
        try:
            run.check()
            fn()
        finally:
            run.live = False
    except typer.Exit:
        raise
    except KeyboardInterrupt:
        _error(run, "interrupted", 130)
    except Exception as exc:  # the program's boundary: every error ends as one line and an exit code
        if run.interrupted:  # a Ctrl-C that a library turned into another exception
            _error(run, "interrupted", 130)
        if isinstance(exc, CsgfitError):
            _error(run, str(exc) or type(exc).__name__, getattr(exc, "exit_code", 1))
        from importlib import import_module

        # regpn / pipelines parameter errors are ValueErrors with one-line messages
        kinds = [getattr(import_module("pipelines"), "PipelineError", ()),
                 getattr(import_module("regpn.params"), "ParameterError", ())]
        for kind, code in zip(kinds, (6, 4)):
            if kind and isinstance(exc, kind):
                _error(run, str(exc), code)
        # anything else is a bug of ours: still one line (the traceback with -v), exit 1
        _error(run, f"internal error ({type(exc).__name__}: {exc}); please report it with the output of -v", 1)


def _error(run: _Run, message: str, code: int) -> None:
    if run.verbose:
        import traceback

        traceback.print_exc()
    _console().print(f"[red]error:[/red] {' '.join(str(message).split())}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _console(stderr: bool = True):
    from rich.console import Console

    return Console(stderr=stderr, highlight=False)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
