#!/usr/bin/env bash
# Session 2: regpn_plus on the `industrial` preset (boxes, cylinders, spheres, rounded blocks, prisms) for the
# pipeline's clusters, with scan-like augmentation (clusters are often partial, open patches). 900 s budget.
#   regpn make-dataset --preset industrial --train 9300 --test 500 --points 512 --pool 1536 --seed 0 --no-ply \
#       --out data/industrial
cd "$(dirname "$0")/../.."
echo "=== industrial $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"
.venv/bin/regpn train --model regpn_plus --data data/industrial --out runs/industrial --epochs 40 --batch 32 \
   --lr 1e-3 --seed 0 --threads 2 --time-budget ${BUDGET:-900} --augment-json '{"clean": 0.4}'
echo "=== done industrial $(date -u +%FT%TZ)"
