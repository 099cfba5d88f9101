"""build123d scripts of real fits: does each one run in a fresh interpreter and rebuild its tree's solid?

    python benchmarks/designs.py            # first: the fits (tree.json files in out/benchmarks/designs)
    python benchmarks/cad_scripts.py [--trees out/benchmarks/designs] [--timeout 300]

Every ``*.tree.json`` under ``--trees`` is written as a build123d script (``csgfit.exchange.script``), which runs
in its own ``python`` process (``python part.py part.stl``: it prints the exact B-rep volume); that volume is
compared with the manifold mesh of the same tree at 256 x 128 (``csgfit.csg.evaluate.mesh_of``), and the
symmetric difference of the script's STL and that mesh (manifold3d) is measured as a share of the volume.
Writes benchmarks/results/cad_scripts.json and .md.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, relative_paths, result_path, write_result  # noqa: E402
from external import fmt, table  # noqa: E402

NAME = "cad_scripts"


def check(tree_path: Path, out: Path, timeout: float) -> dict:
    """One tree: its script, run, compared with its mesh."""
    import manifold3d
    import numpy as np
    import trimesh

    from csgfit.csg.evaluate import mesh_of
    from csgfit.csg.serialize import read_tree_json
    from csgfit.exchange.script import export_script

    tree = read_tree_json(tree_path).tree
    stem = f"{tree_path.parent.name}_{tree_path.name.split('.')[0]}"
    script = export_script(tree, out / f"{stem}.py")
    stl = out / f"{stem}.stl"
    row = {"tree": str(tree_path), "n_prims": tree.n_primitives, "patterns": len(tree.patterns()),
           "free_form": sum(p.kind == "supershape" for p in tree.primitives()), "ok": False, "error": None}
    t = time.perf_counter()
    try:
        run = subprocess.run([sys.executable, str(script), str(stl)], capture_output=True, text=True,
                             timeout=timeout, cwd=out)
    except subprocess.TimeoutExpired:
        return {**row, "error": f"timeout after {timeout:g} s", "seconds": timeout}
    row["seconds"] = time.perf_counter() - t
    if run.returncode != 0:
        lines = [line for line in run.stderr.strip().splitlines() if line.strip()]
        return {**row, "error": (lines[-1] if lines else f"exit {run.returncode}")[:300]}
    volume = float(run.stdout.splitlines()[0].split("volume")[-1])
    row["warned"] = "warning" in run.stdout  # the script's own check against the fit's volume
    mesh = mesh_of(tree, n_theta=256, n_phi=128)

    def manifold(m):
        return manifold3d.Manifold(manifold3d.Mesh(np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)))

    a, b = manifold(trimesh.load(stl, force="mesh")), manifold(mesh)
    if a.status() != manifold3d.Error.NoError or a.is_empty():  # the STL is no closed manifold: no XOR
        return {**row, "ok": True, "script_volume": volume, "mesh_volume": float(mesh.volume),
                "rel_volume_diff": volume / float(mesh.volume) - 1.0, "xor_share": None,
                "error": f"its STL is not a closed manifold ({a.status().name})"}
    xor = (a - b).volume() + (b - a).volume()
    return {**row, "ok": True, "script_volume": volume, "mesh_volume": float(mesh.volume),
            "rel_volume_diff": volume / float(mesh.volume) - 1.0, "xor_share": xor / float(mesh.volume)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trees", default=str(REPO / "out" / "benchmarks" / "designs"))
    ap.add_argument("--out", default=str(REPO / "out" / "benchmarks" / NAME))
    ap.add_argument("--timeout", type=float, default=300.0)
    args = ap.parse_args()
    trees = sorted(Path(args.trees).rglob("*.tree.json"))
    if not trees:
        ap.error(f"no tree.json under {args.trees}: run benchmarks/designs.py first")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for path in trees:
        row = check(path, out, args.timeout)
        rows.append(row)
        print(f"  {path.parent.name}/{path.name:<24} prims {row['n_prims']:>3} patterns {row['patterns']} "
              f"free {row['free_form']}  {'ok' if row['ok'] else row['error']:<6} dV {fmt(row.get('rel_volume_diff'), '+.2e')} "
              f"xor {fmt(row.get('xor_share'), '.2e')}  {fmt(row.get('seconds'), '.1f')} s", flush=True)
    ok = [r for r in rows if r["ok"]]
    within = [r for r in ok if abs(r["rel_volume_diff"]) <= 0.01]
    xors = [r["xor_share"] for r in ok if r["xor_share"] is not None]
    summary = {"n": len(rows), "ran": len(ok), "within_1pct": len(within),
               "median_abs_rel_volume_diff": statistics.median(abs(r["rel_volume_diff"]) for r in ok) if ok else None,
               "max_abs_rel_volume_diff": max(abs(r["rel_volume_diff"]) for r in ok) if ok else None,
               "median_xor_share": statistics.median(xors) if xors else None,
               "max_xor_share": max(xors) if xors else None, "n_xor": len(xors),
               "median_seconds": statistics.median(r["seconds"] for r in ok) if ok else None,
               "n_patterns": sum(r["patterns"] for r in rows), "warned": sum(bool(r.get("warned")) for r in rows),
               "off_and_unwarned": sum(r["ok"] and abs(r["rel_volume_diff"]) > 0.01 and not r.get("warned")
                                       for r in rows)}
    path = write_result(NAME, {"config": vars(args), "summary": summary, "rows": rows})
    header = ["tree", "prims", "patterns", "free-form", "ran", "rel dV", "xor / V", "warned", "s", "error"]
    body = [[Path(r["tree"]).parent.name + "/" + Path(r["tree"]).name, fmt(r["n_prims"]), fmt(r["patterns"]),
             fmt(r["free_form"]), fmt(r["ok"]), fmt(r.get("rel_volume_diff"), "+.2e"), fmt(r.get("xor_share"), ".2e"),
             fmt(r.get("warned")), fmt(r.get("seconds"), ".1f"), r["error"] or ""] for r in rows]
    s = summary
    text = (f"# {NAME}: build123d scripts of the fits, run in a fresh interpreter\n\n"
            f"`python benchmarks/cad_scripts.py` on the trees of `python benchmarks/designs.py`: {s['ran']} of "
            f"{s['n']} scripts ran; {s['within_1pct']} rebuild their tree's volume within 1 % (median |dV| "
            f"{fmt(s['median_abs_rel_volume_diff'], '.2e')}, max {fmt(s['max_abs_rel_volume_diff'], '.2e')}; "
            f"symmetric difference with the tree's mesh over the {s['n_xor']} closed STL files: median {fmt(s['median_xor_share'], '.2e')}, max "
            f"{fmt(s['max_xor_share'], '.2e')} of the volume); median {fmt(s['median_seconds'], '.1f')} s per "
            f"script; {s['warned']} scripts warned that their solid is off the fit's volume, "
            f"{s['off_and_unwarned']} were off without a warning.\n\n" + table(header, body, markdown=True) + "\n")
    md = result_path(NAME, ".md")
    md.write_text(relative_paths(text))
    print(f"\n{text}\nwrote {path} and {md}")


if __name__ == "__main__":
    main()
