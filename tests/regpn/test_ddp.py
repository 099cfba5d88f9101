"""DistributedDataParallel training: 2 gloo processes (`torchrun -m regpn train`) for a few steps; both ranks
end equal, also when a time budget (one clock for all ranks) ends the run mid-epoch."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from regpn.checkpoint import load_checkpoint
from regpn.synth import SynthConfig, write_dataset


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_torchrun_two_ranks_weights_equal(tmp_path):
    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.exists():
        torchrun = shutil.which("torchrun")
    assert torchrun, "torchrun ships with torch"
    data = tmp_path / "data"
    write_dataset(data, SynthConfig(preset="paper", points=64), n_train=40, n_test=4, seed=0, workers=1,
                  write_ply=False, show_progress=False)
    dump = tmp_path / "dump"
    dump.mkdir()
    env = {**os.environ, "REGPN_DUMP_RANK_WEIGHTS": str(dump), "OMP_NUM_THREADS": "1"}
    cmd = [str(torchrun), "--standalone", "--nproc-per-node", "2", "-m", "regpn", "train",
           "--model", "regpn_plus", "--data", str(data), "--out", str(tmp_path / "run"), "--epochs", "200",
           "--time-budget", "1.5",
           "--batch", "8", "--threads", "1", "--model-kwargs",
           '{"width": 0.25, "npoint1": 16, "npoint2": 8, "nsample": 8}']
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    w0 = load_checkpoint(dump / "rank0.safetensors", require=())
    w1 = load_checkpoint(dump / "rank1.safetensors", require=())
    init = __import__("regpn.models", fromlist=["build_model"]).build_model(
        "regpn_plus", width=0.25, npoint1=16, npoint2=8, nsample=8)
    assert w0.keys() == w1.keys()
    params = [k for k, _ in init.named_parameters()]
    assert len(params) > 10
    # all-reduced gradients: identical parameters on both ranks (BatchNorm running stats are per-rank
    # between broadcasts, as in any DDP run; rank 0's are the ones checkpointed)
    diff = [k for k in params if not torch.equal(w0[k], w1[k])]
    assert diff == []
    moved = [k for k, v in init.state_dict().items() if v.is_floating_point() and not torch.equal(v, w0[k])]
    assert len(moved) > 10                                       # and training actually changed them
    assert (tmp_path / "run" / "last.safetensors").is_file()              # rank 0 wrote the checkpoint
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert 0 < summary["steps"] < 200 * 5                        # the budget, not the epochs, ended it
