"""The ``csgfit`` command line (typer + rich).

    csgfit SCAN -o tree.json [--mesh out.stl|ply|obj|glb] [--scad out.scad] [--png out.png]
                             [--pipeline NAME] [--seed N] [--threads N] [-v | -q]
    csgfit mesh tree.json -o out.stl
    csgfit make-scenes --n 50 --seed 0 --out DIR

Fitting a scan is the default command (``csgfit fit SCAN ...`` works too). Errors print one red line on
stderr and exit with the error's ``exit_code`` (see :mod:`csgfit.exceptions`; 130 for Ctrl-C); ``-v``
adds the traceback. Outputs are written only after everything succeeded, each atomically.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Optional

import typer

__all__ = ["app", "main"]

_HELP = """Fit a CSG tree of supershape primitives to a 3D scan.

\b
  csgfit SCAN -o tree.json [--mesh out.stl] [--scad out.scad] [--png out.png]
                           [--pipeline NAME] [--seed N] [--threads N] [-v|-q]
  csgfit mesh tree.json -o out.stl
  csgfit make-scenes --n 50 --seed 0 --out DIR

Fitting is the default command: `csgfit SCAN ...` is `csgfit fit SCAN ...` (see `csgfit fit --help`).
Exit codes: 0 ok, 2 input file / usage, 3 invalid cloud, 4 parameter, 5 output, 6 pipeline,
7 tree.json format, 8 empty cloud, 130 interrupted.
"""

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None, help=_HELP,
                  context_settings={"help_option_names": ["-h", "--help"]})

_SUBCOMMANDS = ("fit", "mesh", "make-scenes", "batch")
_STATE = {"verbose": False, "interrupted": False}


def _on_sigint(signum, frame):
    """Ctrl-C: remember it, then interrupt as Python does. A native extension that is being imported
    when the signal lands (open3d's pybind module) turns the KeyboardInterrupt into an ImportError;
    the flag lets :func:`_guard` still report it as an interruption (exit 130) and not as a crash."""
    _STATE["interrupted"] = True
    raise KeyboardInterrupt


@app.command("fit")
def fit_command(
    scan: Path = typer.Argument(..., help="Scan file (.ply, .pcd, .xyz, .npy ...)", show_default=False),
    output: Path = typer.Option(..., "-o", "--output", help="tree.json to write", show_default=False),
    mesh: Optional[Path] = typer.Option(None, "--mesh", help="also write the solid (.stl, .ply, .obj, .glb, .off)"),
    scad: Optional[Path] = typer.Option(None, "--scad", help="also write an OpenSCAD program"),
    png: Optional[Path] = typer.Option(None, "--png", help="also render scan + fit views (.png)"),
    pipeline: str = typer.Option("default", "--pipeline", "-p", help="pipeline name or YAML path"),
    seed: int = typer.Option(0, "--seed", min=0, help="random seed (same seed, same tree.json)"),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="limit compute threads"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="stage details and tracebacks"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="print errors only"),
) -> None:
    """Fit a scan and write tree.json (and optional mesh / OpenSCAD / PNG outputs)."""
    _STATE["verbose"] = verbose
    _guard(lambda: _fit(scan, output, mesh, scad, png, pipeline, seed, threads, verbose, quiet))


@app.command("mesh")
def mesh_command(
    tree: Path = typer.Argument(..., help="tree.json written by csgfit", show_default=False),
    output: Path = typer.Option(..., "-o", "--output", help="mesh file (.stl, .ply, .obj, .glb, .off)",
                                show_default=False),
    resolution: Optional[str] = typer.Option(None, "--resolution",
                                             help="N_THETA,N_PHI per primitive (default: the tree's pipeline)"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="tracebacks on errors"),
) -> None:
    """Re-mesh a tree.json (the same mesh as the run that wrote it)."""
    _STATE["verbose"] = verbose
    _guard(lambda: _mesh(tree, output, resolution))


@app.command("make-scenes")
def make_scenes_command(
    n: int = typer.Option(50, "--n", min=0, help="number of scenes"),
    seed: int = typer.Option(0, "--seed", min=0, help="seed of the scene seeds"),
    out: Path = typer.Option(..., "--out", help="output folder", show_default=False),
    n_points: int = typer.Option(20000, "--n-points", min=10, help="scan points per scene"),
    noise: float = typer.Option(0.0, "--noise", min=0.0, help="noise sigma as a fraction of the diagonal"),
    outliers: float = typer.Option(0.0, "--outliers", min=0.0, max=1.0, help="fraction of outliers"),
    random_pose: bool = typer.Option(False, "--random-pose", help="random rotation/translation per part"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bar"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="tracebacks on errors"),
) -> None:
    """Write synthetic parts (scan.ply, mesh.ply, tree.json per scene) for tests and benchmarks."""
    _STATE["verbose"] = verbose

    def run():
        from .scenes import write_scenes

        out.mkdir(parents=True, exist_ok=True)
        folders = write_scenes(n, seed, out, n_points=n_points, random_pose=random_pose, progress=not quiet,
                               noise=noise, outliers=outliers)
        if not quiet:
            _console().print(f"wrote {len(folders)} scenes to {out}")
    _guard(run)


@app.command("batch")
def batch_command(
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
    _STATE["verbose"] = verbose

    def run():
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
    _guard(run)


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; ``csgfit SCAN ...`` is routed to the ``fit`` command."""
    import signal

    args = list(sys.argv[1:] if argv is None else argv)
    if argv is None and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _on_sigint)  # only as the console script: a host program keeps its own
    if args and args[0] not in _SUBCOMMANDS and args[0] not in ("-h", "--help"):
        args = ["fit", *args]
    try:
        app(args=args, prog_name="csgfit", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code
        code = int(code) if isinstance(code, int) else (0 if code is None else 1)
    except KeyboardInterrupt:  # pragma: no cover - raised outside a command (e.g. at import)
        _console().print("[red]error:[/red] interrupted", highlight=False)
        code = 130
    else:
        code = 0
    if code == 130 and _STATE["interrupted"]:
        # A Ctrl-C that cut a native module's initialisation (open3d) leaves it half set up, and its
        # finalisers then turn the exit status into 1; our outputs are already cleaned up: leave now.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return code


# ------------------------------------------------------------------------------------------------
# commands
# ------------------------------------------------------------------------------------------------
def _fit(scan, output, mesh, scad, png, pipeline, seed, threads, verbose, quiet):
    from ._atomic import check_output_path
    from .api import fit_primitives
    from .exceptions import OutputError

    outputs = [(output, "tree")] + [(p, kind) for p, kind in ((mesh, "mesh"), (scad, "scad"), (png, "png"))
                                    if p is not None]
    dests = [check_output_path(p) for p, _ in outputs]  # fail before minutes of work
    if len(set(dests)) != len(dests):
        raise OutputError("two outputs name the same file; give each output its own path")
    if mesh is not None:
        from .export import MESH_FORMATS

        if mesh.suffix.lower() not in MESH_FORMATS:
            raise OutputError(f"unsupported mesh extension {mesh.suffix or '(none)'!r} for {str(mesh)!r}; "
                              f"expected one of {', '.join(MESH_FORMATS)}")
    console = _console()
    t0 = time.perf_counter()

    def progress(section, key, index, total, seconds):
        if quiet:
            return
        if seconds is None:
            console.print(f"[dim][{index + 1}/{total}] {section} ({key}) ...[/dim]")
        else:
            console.print(f"[green]\u2713[/green] {section} ({key}) {seconds:.2f} s")

    fit = fit_primitives(str(scan), pipeline=pipeline, seed=seed, threads=threads, progress=progress)
    writers: list[tuple[Path, Callable[[str], object]]] = [(output, fit.save)]
    if mesh is not None:
        from .export import export_mesh

        solid = fit.to_mesh()
        writers.append((mesh, lambda tmp: export_mesh(solid, tmp)))
    if scad is not None:
        from .export import export_scad

        writers.append((scad, lambda tmp: export_scad(fit.tree, tmp)))
    if png is not None:
        from .render import render_fit

        pts = fit.details.segmentation.points
        writers.append((png, lambda tmp: render_fit(pts, fit.to_mesh(), tmp, title=os.path.basename(str(scan)))))
    _write_all(writers)
    if not quiet:
        _summary(fit, time.perf_counter() - t0, verbose)


def _mesh(tree, output, resolution):
    from .csg.serialize import read_tree_json
    from .exceptions import ParameterError
    from .export import export_mesh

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
def _write_all(writers) -> None:
    """Write every output to a hidden temporary file beside its destination, then move all into place;
    on any failure remove every temporary file and leave the destinations untouched."""
    from ._atomic import check_output_path

    temps: list[tuple[str, Path]] = []
    try:
        for dest, write in writers:
            real = check_output_path(dest)
            fd, tmp = tempfile.mkstemp(dir=real.parent, prefix=f".{real.stem}.", suffix=f".part{real.suffix}")
            os.close(fd)
            temps.append((tmp, real))
            write(tmp)
        mask = os.umask(0o022)
        os.umask(mask)
        for tmp, real in temps:  # mkstemp makes 0600 files: give them the mode a normal create would
            os.chmod(tmp, (real.stat().st_mode & 0o7777) if real.exists() else (0o666 & ~mask))
        for tmp, real in temps:
            os.replace(tmp, real)
        temps = []
    finally:
        for tmp, _ in temps:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _summary(fit, seconds, verbose):
    from rich.table import Table

    m = fit.metrics
    table = Table(title="csgfit", show_header=True, header_style="bold")
    for col in ("primitives", "cd", "coverage", "valid", "seconds"):
        table.add_column(col, justify="right")
    cov = m.get("coverage")
    table.add_row(str(m.get("n_prims")), _num(m.get("cd")), "-" if cov is None else f"{cov:.3f}",
                  "yes" if m.get("valid") else "NO", f"{seconds:.1f}")
    console = _console(stderr=False)
    console.print(table)
    if m.get("fallback"):
        console.print(f"[yellow]warning: no CSG tree could be built; wrote the fallback ({m['fallback']})[/yellow]")
    if verbose:
        console.print("stages: " + ", ".join(f"{k} {v:.2f} s" for k, v in fit.timings.items()))
        console.print(f"tree: {fit.tree.expression()}")


def _num(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def _guard(fn: Callable[[], None]) -> None:
    """Run a command body; typed errors -> one red line on stderr + their exit code."""
    from .exceptions import CsgfitError

    try:
        fn()
    except KeyboardInterrupt:
        _error("interrupted", 130)
    except CsgfitError as exc:
        _error(str(exc) or type(exc).__name__, getattr(exc, "exit_code", 1))
    except Exception as exc:
        if _STATE["interrupted"]:  # Ctrl-C that a native import re-raised as another exception
            _error("interrupted", 130)
        from importlib import import_module

        # regpn / pipelines parameter errors are ValueErrors with one-line messages
        kinds = [getattr(import_module("pipelines"), "PipelineError", ()),
                 getattr(import_module("regpn.params"), "ParameterError", ())]
        for kind, code in zip(kinds, (6, 4)):
            if kind and isinstance(exc, kind):
                _error(str(exc), code)
        # anything else is a bug of ours: still one line (the traceback with -v), exit 1
        _error(f"internal error ({type(exc).__name__}: {exc}); please report it with the output of -v", 1)


def _error(message: str, code: int) -> None:
    if _STATE["verbose"]:
        import traceback

        traceback.print_exc()
    _console().print(f"[red]error:[/red] {' '.join(str(message).split())}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _console(stderr: bool = True):
    from rich.console import Console

    return Console(stderr=stderr, highlight=False)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
