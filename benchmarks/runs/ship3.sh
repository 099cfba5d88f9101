#!/usr/bin/env bash
# Session 3: regpn_plus from scratch in one 60-minute budget on the idle machine (the session-1/2 chain
# spent its 3,535 s in three stages on a shared machine: 6,267 steps at ~0.33 s/step; idle a step takes
# ~0.12 s). Data: the paper train split + 2 x 24,000 extra paper-preset objects (seeds 1 and 2, disjoint from
# the test seed streams) with 1,536-point pools; scan-like augmentation on half the objects and random y / z
# flips (exact symmetries) on all.
#   regpn make-dataset --preset paper --train 24000 --test 0 --val-fraction 0 --points 512 --pool 1536 \
#       --seed 1 --no-ply --out data/paper_extra     (and --seed 2 --out data/paper_extra2)
cd "$(dirname "$0")/../.."
echo "=== ship3 $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"
.venv/bin/regpn train --model regpn_plus --data data/paper --extra-data data/paper_extra \
   --extra-data data/paper_extra2 --out runs/ship3 --epochs 40 --batch 32 --lr 1e-3 --seed 4 --threads 2 \
   --time-budget ${BUDGET:-3600} --augment-json '{"clean": 0.5, "flips": true}' ${RESUME:+--resume}
echo "=== done ship3 $(date -u +%FT%TZ)"
