#!/usr/bin/env bash
# After the Table III runs: continue regpn_plus from its Table III checkpoint for the shipped weights.
cd "$(dirname "$0")/../.."
while pgrep -f train_table3.sh > /dev/null; do sleep 20; done
echo "=== ship $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"
.venv/bin/regpn train --model regpn_plus --data data/paper --out runs/ship --epochs 40 --batch 32 --lr 5e-4 \
   --seed 1 --threads 2 --time-budget ${BUDGET:-1200} --init runs/table3/regpn_plus/best.pt
echo "=== done ship $(date -u +%FT%TZ)"
