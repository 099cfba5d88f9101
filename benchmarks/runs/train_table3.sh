#!/usr/bin/env bash
# Table III runs: same data, seed, batch, lr and an equal wall-clock training budget per model.
set -u
cd "$(dirname "$0")/../.."
BUDGET=${BUDGET:-900}
for m in ${MODELS:-regpn_plus regpn pointnet_mo pointnet_mt}; do
  if [ -f runs/table3/$m/summary.json ]; then echo "skip $m"; continue; fi
  echo "=== $m $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"
  .venv/bin/regpn train --model $m --data data/paper --out runs/table3/$m --epochs 40 --batch 32 --lr 1e-3 \
     --seed 0 --threads 2 --time-budget $BUDGET $( [ -f runs/table3/$m/last.pt ] && echo --resume )
  echo "=== done $m $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"
done
