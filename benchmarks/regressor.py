"""The shipped regressor: throughput and robustness (both modes) on freshly generated paper-preset test sets.

    python benchmarks/regressor.py [--n 300] [--threads 2] [--weights default] [--baseline OLD.safetensors]
                                   [--conditions clean,noise 0.5%,...] [--seed0 1000] [--speed-only] [--name NAME]

Throughput: clouds/s of Regressor.predict on 1,024 clouds (batch 256), network alone and with refinement,
beside, in the same run, the unchunked path and the same predictor on the set-abstraction index ops before
commit 3c12dfa (FPS as a torch loop, ball query on exact distances, no blocks of centres).
Robustness: clean, Gaussian noise sigma 0.5 / 1 / 2 % of the diagonal, 5 % outliers, 30 % missing (partial,
cut by a random plane), non-uniform density (``--conditions``: a comma-separated subset). Test seeds (``--seed0``
+ k, default 1000 + k, for the k-th of all conditions) are disjoint from the training seeds (0 and 1).
Writes benchmarks/results/regressor.json and regressor.md after each condition (``regressor_<weights>`` for other
weights; ``--speed-only``: regressor_speed[_<weights>].json).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402

CONDITIONS = {
    "clean": {},
    "noise 0.5%": {"noise": 0.005},
    "noise 1%": {"noise": 0.01},
    "noise 2%": {"noise": 0.02},
    "outliers 5%": {"outliers": 0.05},
    "partial 30%": {"partial": 0.3},
    "non-uniform": {"nonuniform": 2.0},
}


def _seconds(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=300, help="objects per condition")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", default="default")
    ap.add_argument("--iou-limit", type=int, default=50)
    ap.add_argument("--speed-only", action="store_true",
                    help="throughput only (writes benchmarks/results/regressor_speed[_<weights>].json)")
    ap.add_argument("--baseline", default=None,
                    help="another weights file (.safetensors) evaluated on the same clouds, e.g. an earlier version")
    ap.add_argument("--name", default=None,
                    help="result name (default regressor[_speed] for the default weights, else with _<weights>)")
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="comma-separated subset of the conditions")
    ap.add_argument("--seed0", type=int, default=1000, help="test set seed of the first condition (+ k for the k-th)")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "n", "conditions")
    wanted = [c.strip() for c in args.conditions.split(",") if c.strip()]
    unknown = sorted(set(wanted) - set(CONDITIONS))
    if unknown:
        ap.error(f"unknown conditions {unknown}; expected some of {list(CONDITIONS)}")

    import numpy as np
    import torch

    import regpn
    import regpn.predict
    from regpn.checkpoint import load_checkpoint, shipped_weights
    from regpn.evaluate import format_table, full_report
    from regpn.models import build_model
    from regpn.synth import SynthConfig, generate_split

    from regpn.threads import hold_thread_limit, thread_limit
    hold_thread_limit(args.threads, blas=False, openmp=False)  # torch's pool, for the whole run
    reg = regpn.load_default(args.weights)
    preset = reg.meta.get("preset", "paper")

    # throughput: Regressor.predict (BatchNorm folded; chunks of 32 clouds on `threads` worker threads with one
    # intra-op thread each) against the unchunked path measured in the same run: the unfolded model, one
    # call per batch of 256 clouds with `threads` intra-op threads (the plain, unchunked predictor; it
    # shares the current layer code, so changes to the layers speed up both sides).
    big = generate_split(SynthConfig(preset=preset), 1024, 999, "test", workers=2)["points"]
    ck = load_checkpoint(shipped_weights(args.weights))
    raw = build_model(ck["model"], **ck["config"])
    raw.load_state_dict(ck["state_dict"])
    raw.eval()

    def old_path():
        with torch.inference_mode():
            for i in range(0, 1024, 256):
                raw.decode(raw(torch.from_numpy(big[i:i + 256])))

    def timed(fn, n_clouds, repeats=3):
        fn()  # warm-up
        best = min(_seconds(fn) for _ in range(repeats))
        return n_clouds / best

    # plain set-abstraction index ops (FPS as a torch loop, ball query on exact pairwise distances, no blocks
    # of centres), swapped in for a third path in the same run
    import regpn.models.layers as layers
    from regpn.ops.grouping import square_distance
    from regpn.ops.sampling import _fps

    def ball_query_exact(radius, nsample, xyz, new_xyz):
        with thread_limit(1, blas=False, openmp=False), torch.no_grad():
            N = xyz.shape[1]
            count = (square_distance(new_xyz, xyz) < radius * radius).to(torch.int32).cumsum(-1, dtype=torch.int32)
            wanted = torch.arange(1, nsample + 1, dtype=torch.int32).expand(*count.shape[:2], nsample)
            idx = torch.searchsorted(count, wanted.contiguous())
            return torch.where(idx == N, idx[..., :1], idx)

    def previous_ops():
        saved = layers.farthest_point_sample, layers.ball_query, layers.BLOCK_ROWS
        layers.farthest_point_sample = lambda xyz, n: _fps(xyz, n, None)
        layers.ball_query, layers.BLOCK_ROWS = ball_query_exact, 1 << 40
        try:
            reg.predict(big)
        finally:
            layers.farthest_point_sample, layers.ball_query, layers.BLOCK_ROWS = saved

    base = regpn.predict.Regressor.from_checkpoint(args.baseline) if args.baseline else None
    # the paths alternate, 7 rounds: the machine's speed drifts; medians and the median ratios reported
    pairs, prev_runs, base_runs = [], [], []
    for _ in range(7):
        pairs.append((timed(old_path, 1024, 1), timed(lambda: reg.predict(big), 1024, 1)))
        prev_runs.append(timed(previous_ops, 1024, 1))
        if base is not None:  # the baseline weights through the same predictor (e.g. without the profile head)
            base_runs.append(timed(lambda: base.predict(big), 1024, 1))
    old_rate = float(np.median([o for o, _ in pairs]))
    net_rate = float(np.median([n for _, n in pairs]))
    pair_ratio = float(np.median([n / o for o, n in pairs]))
    prev_rate = float(np.median(prev_runs))
    prev_ratio = float(np.median([n / p for (_, n), p in zip(pairs, prev_runs)]))
    # what limits it: the index ops (FPS + ball query, no learning) of one 32-cloud chunk vs its whole forward
    from regpn.ops import ball_query, farthest_point_sample, index_points
    enc = reg.model.encoder
    xc = torch.from_numpy(big[:32])
    xc = xc / xc.norm(dim=-1).mean(1).view(-1, 1, 1)

    def index_ops():
        c1 = index_points(xc, farthest_point_sample(xc, enc.sa1.npoint))
        ball_query(enc.sa1.radius, enc.sa1.nsample, xc, c1)
        c2 = index_points(c1, farthest_point_sample(c1, enc.sa2.npoint))
        ball_query(enc.sa2.radius, enc.sa2.nsample, c1, c2)

    with thread_limit(1, blas=False, openmp=False), torch.inference_mode():
        chunk_fwd = 32 / timed(lambda: reg.model(xc), 32, 5)
        chunk_idx = 32 / timed(index_ops, 32, 5)
    ref_rate = timed(lambda: reg.predict(big[:256], refine=True), 256, 1)
    speed = {"network_clouds_per_s": net_rate, "unchunked_path_clouds_per_s": old_rate,
             "network_clouds_per_s_runs": [n for _, n in pairs], "unchunked_path_runs": [o for o, _ in pairs],
             "speedup_vs_unchunked_path": pair_ratio, "previous_index_ops_clouds_per_s": prev_rate,
             "previous_index_ops_runs": prev_runs, "speedup_vs_previous_index_ops": prev_ratio,
             "refined_clouds_per_s": ref_rate,
             **({"baseline_clouds_per_s": float(np.median(base_runs)), "baseline_runs": base_runs,
                 "speed_vs_baseline": float(np.median([n / b for (_, n), b in zip(pairs, base_runs)]))}
                if base_runs else {}),
             "chunk": reg.chunk, "threads": args.threads,
             "one_chunk_forward_s": chunk_fwd, "one_chunk_index_ops_s": chunk_idx,
             "index_ops_share": chunk_idx / chunk_fwd}
    print(f"throughput: network {net_rate:.0f} clouds/s (unchunked path {old_rate:.0f}, "
          f"x{pair_ratio:.2f}; previous index ops {prev_rate:.0f}, x{prev_ratio:.2f}; "
          f"range {min(n for _, n in pairs):.0f}-{max(n for _, n in pairs):.0f}), refined {ref_rate:.0f} clouds/s; FPS + ball query "
          f"{100 * chunk_idx / chunk_fwd:.0f} % of a chunk's forward pass")
    if base_runs:
        print(f"baseline weights {speed['baseline_clouds_per_s']:.0f} clouds/s; ratio x{speed['speed_vs_baseline']:.2f}")

    suffix = "" if args.weights == "default" else f"_{args.weights}"
    if args.speed_only:
        write_result(args.name or f"regressor_speed{suffix}", {"config": vars(args), "speed": speed})
        return
    rows, results = {}, {}
    name = args.name or f"regressor{suffix}"
    done: list[str] = []

    def save() -> str:
        """The .md and .json of the conditions finished so far (rewritten after each: a stopped run keeps them)."""
        table = format_table(rows)
        left = [c for c in wanted if c not in done]
        md = (f"# Shipped regressor ({args.weights}): robustness, {args.n} objects per condition\n\n"
              + (f"**Partial:** {len(done)} of {len(wanted)} conditions (not run: {', '.join(left)}).\n\n"
                 if left else "")
              + f"Throughput ({args.threads} threads, chunks of {reg.chunk}): network {net_rate:.0f} clouds/s "
              f"(median of 7 alternating runs; unchunked path, batch 256 with 2 intra-op threads, unfolded: {old_rate:.0f}; x{pair_ratio:.2f} in the same run; "
              f"the index ops before 3c12dfa: {prev_rate:.0f}, x{prev_ratio:.2f}), "
              f"with refinement {ref_rate:.0f} clouds/s. FPS + ball query take {100 * chunk_idx / chunk_fwd:.0f} % "
              f"of a chunk's forward pass."
              + (f" Baseline weights through the same predictor: {speed['baseline_clouds_per_s']:.0f} clouds/s, "
                 f"ratio x{speed['speed_vs_baseline']:.2f} (median of the rounds' ratios)." if base_runs else "")
              + (f" Rows marked `baseline` are {relative_paths(args.baseline)} on the same clouds." if base else "")
              + f"\n\n{table}\n")
        result_path(name, ".md").write_text(md)
        write_result(name, {"config": vars(args), "speed": speed, "conditions": CONDITIONS, "results": results,
                            "conditions_done": list(done), "complete": not left})
        return md

    for k, (cond, kw) in enumerate(CONDITIONS.items()):
        if cond not in wanted:
            continue
        data = generate_split(SynthConfig(preset=preset, **kw), args.n, args.seed0 + k, "test", workers=2)
        pts, true = data["points"], data["params"]
        for tag, r in (("", reg), ("baseline ", base)):
            if r is None:
                continue
            for mode, refine in (("network", False), ("refined", True)):
                pred = r.predict(pts, refine=refine)
                rep = full_report(pred, true, r.preset, geometry_limit=args.n, iou_limit=args.iou_limit)
                rows[f"{tag}{cond} / {mode}"] = rep
                results.setdefault(cond, {})[f"{tag}{mode}".replace(" ", "_")] = rep
                print(f"{tag}{cond:12s} {mode:8s} symmetry {rep['symmetry_acc']:.3f} "
                      f"cd median {rep['cd_median']:.5f}", flush=True)
        done.append(cond)
        md = save()
    print(md if done else save())


if __name__ == "__main__":
    main()
