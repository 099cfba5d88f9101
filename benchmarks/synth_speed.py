"""Objects per second of the synthetic data generator (paper preset, 512 points, ASCII PLY + cache).

    python benchmarks/synth_speed.py [--n 1160] [--workers 2] [--pool 0]

Measures a run of N objects through regpn.synth.write_dataset (the same code as `regpn make-dataset`)
and extrapolates to the full 11,600-object paper set (target: under 2 minutes on 2 cores). Also times a
single-worker run of the same size in the same process, as the in-run baseline.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, write_result  # noqa: E402

from regpn.synth import SynthConfig, write_dataset  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=1160, help="objects (train + test; 10 %% of the paper set)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--pool", type=int, default=0)
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "n")
    cfg = SynthConfig(preset="paper", points=512, pool=args.pool)
    n_train = int(args.n * 9300 / 11600)
    rows = {}
    for workers in sorted({1, args.workers}):
        with tempfile.TemporaryDirectory() as d:
            meta = write_dataset(Path(d), cfg, n_train=n_train, n_test=args.n - n_train, seed=0, workers=workers,
                                 show_progress=False)
        rate = args.n / meta["seconds"]
        rows[workers] = {"seconds": meta["seconds"], "objects_per_s": rate, "full_paper_set_s": 11600 / rate}
        print(f"workers={workers}: {args.n} objects in {meta['seconds']:.1f} s = {rate:.0f} objects/s "
              f"-> full 11,600-object paper set ~{11600 / rate:.0f} s")
    speedup = rows[args.workers]["objects_per_s"] / rows[1]["objects_per_s"] if args.workers != 1 else 1.0
    print(f"speed-up {args.workers} workers vs 1: {speedup:.2f}x")
    path = write_result("synth_speed", {"config": {"n": args.n, "pool": args.pool, "preset": "paper",
                                                   "points": 512, "write_ply": True},
                                        "by_workers": rows, "speedup_vs_1_worker": speedup,
                                        "target_full_set_s": 120})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
