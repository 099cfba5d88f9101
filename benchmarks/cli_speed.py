"""End-to-end seconds of the CLI on scanner-like clouds, beside a baseline checkout timed in the same run.

    python benchmarks/cli_speed.py [--scans out/benchmarks/scans] [--setting full_noisy] [--models 067,081,...]
                                   [--threads 2] [--repeat 1] [--baseline PATH] [--name cli_speed]

What a user waits for: ``csgfit SCAN -o tree.json --threads 2 -q`` from the process start (Python, open3d and
the rest imported) to its exit, one run at a time, wall clock (``time.perf_counter`` around the child). The
scans are the ``<model>/<setting>_scan.ply`` clouds that benchmarks/scans.py writes (run it first; default: the
40 InverseCSG models' full_noisy scans). With ``--baseline PATH`` (another checkout of this repository, e.g. a
``git worktree`` of an older commit) every model also runs with that checkout first on ``PYTHONPATH``, A and B in
turn (A B A B ...), so a drift of the machine's speed moves both; ``ratio`` is A / B per model, ``same tree``
whether the two wrote the same tree.json byte for byte. A third yardstick,
``imports``, times a process that only imports what a fit imports (open3d, scipy, trimesh, manifold3d, csgfit;
not torch since the shipped weights run on :mod:`regpn.runtime`) and exits: the part of the wait no fit can
remove. Writes benchmarks/results/<name>.json and .md.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, commit_id, mark_partial_if_subset, relative_paths, write_result  # noqa: E402

IMPORTS = ("import csgfit; import open3d, scipy.optimize, scipy.spatial, trimesh, manifold3d; "
           "import csgfit.cli, csgfit.api, csgfit.stages")  # csgfit first, as in the CLI (csgfit._open3d_import)


def _cli() -> list[str]:
    exe = shutil.which("csgfit") or str(Path(sys.executable).with_name("csgfit"))
    return [exe]


def _env(checkout: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(checkout)
    return env


def _timed(cmd: list[str], env: dict, timeout: float) -> tuple[float, int]:
    t = time.perf_counter()
    try:
        rc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            timeout=timeout).returncode
    except subprocess.TimeoutExpired:
        rc = -9
    return time.perf_counter() - t, rc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", default="out/benchmarks/scans")
    ap.add_argument("--setting", default="full_noisy")
    ap.add_argument("--models", default="", help="comma-separated; default every model folder with the setting's scan")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--baseline", default="", help="a checkout of the baseline code, put first on PYTHONPATH")
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--name", default="cli_speed")
    args = ap.parse_args(argv)
    mark_partial_if_subset(args, ap, "models")

    scans = Path(args.scans)
    models = [m for m in args.models.split(",") if m] or sorted(
        p.name for p in scans.iterdir() if (p / f"{args.setting}_scan.ply").is_file())
    if not models:
        print(f"no {args.setting}_scan.ply under {scans}: run benchmarks/scans.py first", file=sys.stderr)
        return 2
    baseline = Path(args.baseline).resolve() if args.baseline else None
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out_a, out_b = Path(tmp) / "a.json", Path(tmp) / "b.json"
        for m in models:
            scan = str(scans / m / f"{args.setting}_scan.ply")

            def cmd(out):
                return _cli() + [scan, "-o", str(out), "--threads", str(args.threads), "-q"]

            row = {"model": m, "a": [], "b": [], "imports": [], "rc_a": [], "rc_b": []}
            for _ in range(args.repeat):
                sec, rc = _timed(cmd(out_a), _env(REPO), args.timeout)
                row["a"].append(sec)
                row["rc_a"].append(rc)
                if baseline is not None:
                    sec, rc = _timed(cmd(out_b), _env(baseline), args.timeout)
                    row["b"].append(sec)
                    row["rc_b"].append(rc)
                    # the same tree.json byte for byte (both runs wrote one)?
                    row["same_tree"] = out_a.is_file() and out_b.is_file() and \
                        out_a.read_bytes() == out_b.read_bytes()
                for f in (out_a, out_b):
                    f.unlink(missing_ok=True)
                row["imports"].append(_timed([sys.executable, "-c", IMPORTS], _env(REPO), args.timeout)[0])
            row["a_s"] = statistics.median(row["a"])
            row["imports_s"] = statistics.median(row["imports"])
            if baseline is not None:
                row["b_s"] = statistics.median(row["b"])
                row["ratio"] = row["a_s"] / row["b_s"]
            rows.append(row)
            print(f"  {m:26s} {row['a_s']:6.2f} s" + (f"  baseline {row['b_s']:6.2f} s  ratio {row['ratio']:.3f}"
                                                      if baseline is not None else "")
                  + f"  imports {row['imports_s']:.2f} s  rc {row['rc_a']}", flush=True)
    a = [r["a_s"] for r in rows]
    summary = {"n": len(rows), "median_s": statistics.median(a), "mean_s": statistics.mean(a),
               "at_most_5s": sum(x <= 5.0 for x in a), "imports_median_s": statistics.median(r["imports_s"] for r in rows),
               "failed": sum(any(rc != 0 for rc in r["rc_a"]) for r in rows)}
    if baseline is not None:
        b = [r["b_s"] for r in rows]
        summary.update(baseline_median_s=statistics.median(b), ratio_median=statistics.median(r["ratio"] for r in rows),
                       baseline_commit=commit_id(baseline), baseline_failed=sum(any(rc != 0 for rc in r["rc_b"])
                                                                               for r in rows),
                       same_tree=sum(bool(r.get("same_tree")) for r in rows))
    config = {"scans": args.scans, "setting": args.setting, "models": models, "threads": args.threads,
              "repeat": args.repeat, "baseline": f"a checkout of {commit_id(baseline)[:7]}" if baseline else None,
              "command": "csgfit SCAN -o tree.json --threads N -q"}
    path = write_result(args.name, {"config": config, "summary": summary, "rows": rows})
    md = [f"# CLI end to end ({args.setting} scans, {args.threads} threads)", "",
          f"Config: `{relative_paths(config)}`", "",
          f"Median {summary['median_s']:.2f} s (mean {summary['mean_s']:.2f}), {summary['at_most_5s']} / {len(rows)} "
          f"at most 5 s; a process that only imports the modules: median {summary['imports_median_s']:.2f} s."]
    if baseline is not None:
        md.append(f"Baseline {summary['baseline_commit']}: median {summary['baseline_median_s']:.2f} s; median ratio "
                  f"{summary['ratio_median']:.3f} (this / baseline, pair by pair); tree.json byte-identical to the "
                  f"baseline's for {summary['same_tree']} / {len(rows)}.")
    md += ["", "| model | s | baseline s | ratio | imports s | same tree |", "|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['model']} | {r['a_s']:.2f} | {r.get('b_s', float('nan')):.2f} | {r.get('ratio', float('nan')):.3f} "
                  f"| {r['imports_s']:.2f} | {'yes' if r.get('same_tree') else ('no' if 'same_tree' in r else '')} |")
    path.with_suffix(".md").write_text("\n".join(md) + "\n")
    print(f"wrote {path} and {path.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
