#!/usr/bin/env bash
# Session 2: fine-tune the shipped regpn_plus (runs/ship/best.pt, 2035 s of training so far) for another
# 1500 s (total < 60 min) on the paper train split + 24,000 extra paper-preset objects (seed 1, disjoint from
# the test seed stream) with scan-like augmentation (regpn.augment; half the objects left clean).
#   regpn make-dataset --preset paper --train 24000 --test 0 --val-fraction 0 --points 512 --pool 1536 \
#       --seed 1 --no-ply --out data/paper_extra
cd "$(dirname "$0")/../.."
echo "=== ship2 $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"
.venv/bin/regpn train --model regpn_plus --data data/paper --extra-data data/paper_extra --out runs/ship2 \
   --epochs 40 --batch 32 --lr 5e-4 --seed 2 --threads 2 --time-budget ${BUDGET:-1500} \
   --init runs/ship/best.pt --augment-json '{"clean": 0.5}'
echo "=== done ship2 $(date -u +%FT%TZ)"
