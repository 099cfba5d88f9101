"""Profile fit_primitives on the speed benchmark's scan and compare per-stage seconds with another commit.

    python benchmarks/profile_pipeline.py [--points 200000] [--kind flange] [--threads 2] [--top 25]
                                          [--compare OLD [--against NEW]] [--repeat 3]

The scan is benchmarks/speed.py's (``benchmark_scan``: ``make_scene(kind, 0)``, ``scan_scene(..., seed=0)``).

- profile: one warm-up call, then ``fit_primitives(scan, seed=0, threads=...)`` under pyinstrument (1 ms
  sampling) in this process; prints the call tree and the top functions by self and by cumulative seconds
  (a function's cumulative time counts each call stack once, so recursion is not double counted) and writes
  benchmarks/results/profile_pipeline.txt (the tree).
- ``--compare OLD``: ``git worktree add --detach`` of OLD and of NEW (default HEAD) into a temporary folder;
  each fit runs in a fresh subprocess with this interpreter, ``cwd`` and ``PYTHONPATH`` set to that worktree
  (benchmarks/external.py's child: heavy imports outside the timed call), alternating OLD, NEW ``--repeat``
  times on the same scan file. Reports the median seconds per stage and NEW / OLD ratios, and whether the two
  commits wrote byte-identical tree.json files.

Writes benchmarks/results/profile_pipeline.json.
"""
from __future__ import annotations

import argparse
import filecmp
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, relative_paths, write_result  # noqa: E402
from external import CHILD, REPO, child_env  # noqa: E402
from speed import STAGES, benchmark_scan  # noqa: E402

COLUMNS = (*STAGES, "call")


def profile_fit(scan: Path, *, threads: int, top: int, interval: float = 0.001, warm_up: Path | None = None) -> dict:
    """pyinstrument profile of one fit (after a warm-up fit of ``warm_up``, default the same scan) in this process."""
    from pyinstrument import Profiler

    from csgfit import fit_primitives

    fit_primitives(warm_up or scan, seed=0, threads=threads)  # warm-up: lazy imports, open3d start-up
    profiler = Profiler(interval=interval)
    t0 = time.perf_counter()
    profiler.start()
    fit = fit_primitives(scan, seed=0, threads=threads)
    profiler.stop()
    seconds = time.perf_counter() - t0
    text = profiler.output_text(unicode=False, color=False)
    functions = _function_times(profiler.last_session.root_frame())
    by_self = sorted(functions, key=lambda f: -f["self_s"])[:top]
    by_cum = sorted(functions, key=lambda f: -f["cumulative_s"])[:top]
    return {"seconds": seconds, "timings": fit.timings, "top_self": by_self, "top_cumulative": by_cum,
            "tree_text": text}


def _function_times(root) -> list[dict]:
    """Self and cumulative seconds per function (file:line) over a pyinstrument frame tree."""
    out: dict[tuple, dict] = {}

    def visit(frame, on_stack: frozenset):
        key = (frame.function, frame.file_path_short, frame.line_no)
        row = out.setdefault(key, {"function": frame.function, "file": f"{frame.file_path_short}:{frame.line_no}",
                                   "self_s": 0.0, "cumulative_s": 0.0})
        row["self_s"] += frame.total_self_time
        if key not in on_stack:
            row["cumulative_s"] += frame.time
        for child in frame.children:
            visit(child, on_stack | {key})

    if root is not None:
        visit(root, frozenset())
    return [r for r in out.values() if r["function"] and not r["function"].startswith("[")]


def compare(scan: Path, old: str, new: str, *, threads: int, repeat: int, timeout: float) -> dict:
    """Alternate fits at two commits (fresh subprocesses, worktrees) on one scan; medians and ratios."""
    revs = {"old": _rev(old), "new": _rev(new)}
    runs: dict[str, list] = {"old": [], "new": []}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for side, sha in revs.items():
            trees[side] = Path(tmp) / f"wt_{side}"
            subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(trees[side]), sha], cwd=REPO,
                           check=True)
        try:
            for i in range(repeat):
                for side in ("old", "new"):
                    r = _child_fit(trees[side], scan, Path(tmp) / f"out_{side}", f"run{i}", threads, timeout)
                    runs[side].append(r)
                    print(f"  {side} ({revs[side][:10]}) run {i + 1}: " + _stage_line(r), flush=True)
            identical = all(filecmp.cmp(Path(tmp) / "out_old" / f"run{i}.tree.json",
                                        Path(tmp) / "out_new" / f"run{i}.tree.json", shallow=False)
                            for i in range(repeat))
            deterministic = {side: all(filecmp.cmp(Path(tmp) / f"out_{side}" / "run0.tree.json",
                                                   Path(tmp) / f"out_{side}" / f"run{i}.tree.json", shallow=False)
                                       for i in range(1, repeat)) for side in revs}
        finally:
            for path in trees.values():
                subprocess.run(["git", "worktree", "remove", "--force", str(path)], cwd=REPO, check=False)
    median = {side: {k: float(np.median([r[k] for r in rs])) for k in COLUMNS} for side, rs in runs.items()}
    ratio = {k: median["new"][k] / median["old"][k] if median["old"][k] > 0 else None for k in COLUMNS}
    return {"old": revs["old"], "new": revs["new"], "repeat": repeat, "median_s": median, "ratio_new_over_old": ratio,
            "runs": runs, "tree_json_identical": identical, "deterministic": deterministic}


def _rev(rev: str) -> str:
    return subprocess.run(["git", "rev-parse", "--verify", rev + "^{commit}"], cwd=REPO, capture_output=True,
                          text=True, check=True).stdout.strip()


def _child_fit(root: Path, scan: Path, out_dir: Path, stem: str, threads: int, timeout: float) -> dict:
    """One fit in a fresh interpreter that imports csgfit (and regpn, pipelines) from ``root``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    env = child_env(threads)
    env["PYTHONPATH"] = str(root)
    cmd = [sys.executable, "-c", CHILD, str(scan), str(out_dir), stem, "0", str(threads), "default"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=root, timeout=timeout)
    found = [line for line in proc.stdout.splitlines() if line.startswith("@@RESULT@@")]
    if proc.returncode != 0 or not found:
        raise RuntimeError(f"fit at {root} failed: {proc.stderr.strip()[-2000:]}")
    r = json.loads(found[-1][len("@@RESULT@@"):])
    return {**{k: float(r["timings"][k]) for k in STAGES}, "call": float(r["seconds"])}


def _stage_line(r: dict) -> str:
    return ", ".join(f"{k} {r[k]:.3f}" for k in COLUMNS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--kind", default="flange")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--compare", metavar="OLD", help="commit to compare against (worktree, subprocess fits)")
    ap.add_argument("--against", metavar="NEW", default="HEAD", help="the newer commit (default HEAD)")
    ap.add_argument("--repeat", type=int, default=3, help="alternating runs per commit with --compare")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per subprocess")
    ap.add_argument("--no-profile", action="store_true", help="only the --compare timings")
    ap.add_argument("--slowest", action="store_true",
                    help="profile the slowest input of every setting of benchmarks/results/speed.json instead "
                         "(writes profile_settings.txt / .json)")
    args = ap.parse_args()
    if args.slowest:
        return profile_slowest(threads=args.threads, top=args.top)

    with tempfile.TemporaryDirectory() as tmp:
        scene, scan = benchmark_scan(Path(tmp) / f"scan_{args.points}.ply", args.points, kind=args.kind)
        doc: dict = {"config": {**vars(args), "scene": scene.name, "scan_seed": 0}}
        if not args.no_profile:
            prof = profile_fit(scan, threads=args.threads, top=args.top)
            print(prof["tree_text"])
            for title, key in (("self", "top_self"), ("cumulative", "top_cumulative")):
                print(f"top {args.top} functions by {title} seconds:")
                for f in prof[key]:
                    print(f"  {f['self_s']:7.3f} self  {f['cumulative_s']:7.3f} cum  {f['function']}  {f['file']}")
            print("stages: " + ", ".join(f"{k} {v:.3f}" for k, v in prof["timings"].items()))
            RESULTS.mkdir(parents=True, exist_ok=True)
            (RESULTS / "profile_pipeline.txt").write_text(relative_paths(prof.pop("tree_text")))
            doc["profile"] = prof
        if args.compare:
            cmp = compare(scan, args.compare, args.against, threads=args.threads, repeat=args.repeat,
                          timeout=args.timeout)
            doc["compare"] = cmp
            print(f"\nmedian of {args.repeat} alternating runs, seconds (old {cmp['old'][:10]}, "
                  f"new {cmp['new'][:10]}):")
            print(f"  {'':8s}" + "".join(f"{k:>14s}" for k in COLUMNS))
            for side in ("old", "new"):
                print(f"  {side:8s}" + "".join(f"{cmp['median_s'][side][k]:14.3f}" for k in COLUMNS))
            print(f"  {'new/old':8s}" + "".join(f"{cmp['ratio_new_over_old'][k]:14.2f}" for k in COLUMNS))
            print(f"tree.json byte-identical old vs new: {cmp['tree_json_identical']}; "
                  f"same seed, same bytes across runs: {cmp['deterministic']}")
    path = write_result("profile_pipeline", doc)
    print(f"wrote {path}")


def profile_slowest(*, threads: int, top: int) -> None:
    """The slowest input of each setting of the committed speed result (benchmarks/speed.py), profiled as
    :func:`profile_fit` does (warm-up on examples/flange.ply): the call trees, one section per setting, in
    benchmarks/results/profile_settings.txt; the top functions and stage seconds in profile_settings.json."""
    import speed

    done = json.loads((RESULTS / "speed.json").read_text())
    sections, doc = [], {"speed_commit": done["commit"], "settings": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for setting in done["config"]["settings"]:
            rows = [r for r in done["rows"] if r["setting"] == setting and r["fit"]["status"] == "ok"]
            if not rows:
                continue
            slow = max(rows, key=lambda r: r["fit"]["seconds"])
            clouds = speed.inputs(setting, Path(tmp) / setting, done["config"]["every"])
            cloud = next(path for name, path, _ in clouds if name == slow["name"])
            prof = profile_fit(cloud, threads=threads, top=top, warm_up=REPO / "examples" / "flange.ply")
            head = (f"## {setting}: {slow['name']} ({slow['points']:,d} points; {slow['fit']['seconds']:.2f} s in "
                    f"the speed run, {prof['seconds']:.2f} s here in one process)")
            print(head + "\n" + prof["tree_text"], flush=True)
            sections.append(head + "\n\n" + prof.pop("tree_text"))
            doc["settings"][setting] = {"input": slow["name"], "speed_seconds": slow["fit"]["seconds"], **prof}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "profile_settings.txt").write_text(relative_paths("\n\n".join(sections)))
    path = write_result("profile_settings", doc)
    print(f"wrote {path} and {RESULTS / 'profile_settings.txt'}")


if __name__ == "__main__":
    main()
