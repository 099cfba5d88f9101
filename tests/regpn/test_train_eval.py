"""Training loop, checkpoints/resume, evaluation metrics and the predictor — with tiny models, a few steps."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from regpn.checkpoint import load_checkpoint
from regpn.evaluate import format_table, mean_predictor, param_metrics, shape_cd_iou
from regpn.params import get_preset
from regpn.predict import Regressor
from regpn.refine import refine, refine_and_select, select_best
from regpn.synth import SynthConfig, write_dataset
from regpn.train import TrainConfig, train

TINY = {"regpn_plus": {"width": 0.25, "npoint1": 32, "npoint2": 8, "nsample": 8},
        "pointnet_mo": {"width": 0.125}}


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    write_dataset(d, SynthConfig(preset="paper", points=128, pool=64), n_train=66, n_test=8, seed=0, workers=1,
                  write_ply=False, show_progress=False)
    return d


def test_param_metrics_definitions():
    pr = get_preset("paper")
    true = np.array([[3, 20, 30, 40, 5, 50, 60, 70, 1, 1.0], [9, 100, 15, 15, 1, 15, 15, 110, 1, 1.0]])
    pred = true.copy()
    pred[0, 0] = 3.4          # rounds to 3: hit
    pred[1, 4] = 1.6          # rounds to 2: miss
    pred[0, 1] += 0.05 * 95   # exactly on the tolerance: hit
    pred[1, 1] += 0.06 * 95   # miss
    m = param_metrics(pred, true, pr)
    assert m["symmetry_acc"] == 0.5 and m["m_acc"] == 1.0 and m["M_acc"] == 0.5
    assert m["acc_strict"] == pytest.approx(1 - 2 / 16)
    assert "a" not in m["nmse"] and m["mse"]["a"] == 0.0
    assert m["acc_strict_per_param"]["n1"] == 0.5


def test_mean_predictor_scores_like_metrics_md():
    pr = get_preset("paper")
    tr, _ = pr.sample(2000, np.random.default_rng(0))
    te, _ = pr.sample(300, np.random.default_rng(1))
    m = param_metrics(mean_predictor(tr, len(te)), te, pr)
    assert 0.70 < m["acc_loose"] < 0.78     # METRICS.md: "about 0.75"
    assert m["symmetry_acc"] < 0.03
    cds = [shape_cd_iou(mean_predictor(tr, 1)[0], te[i], with_iou=False)[0] for i in range(8)]
    assert 0.015 < np.median(cds) < 0.06    # METRICS.md: ~0.035


@pytest.mark.slow
def test_cd_iou_identity_and_floor():
    p = np.array([5, 30, 40, 50, 3, 20, 60, 25, 1, 1.0])
    cd, iou = shape_cd_iou(p, p)
    assert cd < 2e-4 and iou == pytest.approx(1.0, abs=1e-6)
    q = p.copy(); q[4] = 4
    cd2, iou2 = shape_cd_iou(q, p)
    assert cd2 > 0.005 and iou2 < 0.97


def test_refine_recovers_exponents_with_true_symmetry():
    pr = get_preset("paper")
    params, _ = pr.sample(6, np.random.default_rng(4))
    from regpn import supershape as ss

    pts = torch.tensor(np.stack([ss.sample_surface(p, 256, i) for i, p in enumerate(params)]))
    init = params.copy(); init[:, [1, 2, 3, 5, 6, 7]] = 60.0
    cand = torch.tensor(np.stack([init, init], 1))
    cand[:, 1, 4] = torch.tensor(params[:, 4] % 9 + 1)        # a wrong M as the second candidate
    out, rms = refine(pts, cand, pr, iters=15)
    best, r = select_best(out, rms)
    assert torch.all(best[:, 4] == torch.tensor(params[:, 4]))  # the residual picks the right M
    cds = [shape_cd_iou(best[i].numpy(), params[i], with_iou=False)[0] for i in range(6)]
    assert np.median(cds) < 5e-4
    # a confident wrong prior does not override a residual that is many times lower ...
    wrong_prior = torch.log(torch.tensor([[0.02, 0.98]] * 6, dtype=torch.float64))
    best2, _ = select_best(out, rms, log_prior=wrong_prior, n_points=256)
    assert torch.equal(best2, best)


def test_two_stage_refinement_polishes_the_front_runners():
    from regpn import supershape as ss

    pr = get_preset("paper")
    params, _ = pr.sample(8, np.random.default_rng(11))
    pts = torch.tensor(np.stack([ss.sample_surface(p, 256, i) for i, p in enumerate(params)]))
    init = params.copy(); init[:, [1, 2, 3, 5, 6, 7]] = 60.0
    # four candidates: the true pair last (the least probable), three wrong M's before it
    cand = torch.tensor(np.stack([init] * 4, 1))
    for k in range(3):
        cand[:, k, 4] = torch.tensor((params[:, 4] + k) % 9 + 1)
    prior = torch.log(torch.tensor([[0.4, 0.3, 0.2, 0.1]] * 8, dtype=torch.float64))
    one, r1 = select_best(*refine(pts, cand, pr, iters=6), log_prior=prior, n_points=256)
    two, r2 = refine_and_select(pts, cand, pr, prior, iters=6, keep=2, polish_iters=12)
    assert torch.all(two[:, 4] == torch.tensor(params[:, 4]))      # the right M, found among the front-runners
    assert bool((r2 <= r1 * (1 + 1e-9)).all()) and float(r2.max()) < float(r1.max())  # polishing lowers it
    # without the second stage it is the one-stage pick
    same, _ = refine_and_select(pts, cand, pr, prior, iters=6, keep=0, polish_iters=0)
    assert torch.equal(same, one)


def test_select_best_prior_breaks_near_ties():
    params = torch.arange(3 * 2 * 10, dtype=torch.float64).view(3, 2, 10)
    rms = torch.tensor([[0.0100, 0.0099], [0.0100, 0.0099], [0.010, 0.005]], dtype=torch.float64)
    prior = torch.log(torch.tensor([[0.7, 0.3], [0.3, 0.7], [0.9, 0.1]], dtype=torch.float64))
    best, r = select_best(params, rms, log_prior=prior, n_points=256)
    # row 0 at 256 points: residual term 256 * log((0.0100 / 0.0099)^2) = 5.1 > prior term 2 * log(0.7 / 0.3) = 1.7
    assert all(bool((best[i] == params[i, 1]).all()) for i in range(3))
    best_lo, _ = select_best(params, rms)
    assert all(bool((best_lo[i] == params[i, 1]).all()) for i in range(3))  # lowest residual everywhere
    best_few, _ = select_best(params, rms, log_prior=prior, n_points=32)  # 32 points: 0.64 < 1.7, the prior wins
    assert bool((best_few[0] == params[0, 0]).all()) and bool((best_few[2] == params[2, 1]).all())
    with pytest.raises(ValueError, match="n_points"):
        select_best(params, rms, log_prior=prior)


@pytest.mark.parametrize("model", ["regpn_plus", "pointnet_mo"])
def test_train_checkpoint_resume_and_predict(tiny_data, tmp_path, model):
    out = tmp_path / model
    cfg = TrainConfig(model=model, data=str(tiny_data), out=str(out), epochs=2, batch=16, lr=3e-3, threads=1,
                      points=128, model_kwargs=TINY[model])
    s1 = train(cfg, show_progress=False)
    assert s1["epochs_run"] == 2 and s1["steps"] == 2 * (60 // 16)
    for f in ("last.safetensors", "best.safetensors", "curves.png", "config.json", "history.json", "summary.json"):
        assert (out / f).is_file(), f
    hist = json.loads((out / "history.json").read_text())
    assert all(np.isfinite(h["train_loss"]) and np.isfinite(h["val_loss"]) for h in hist)
    # determinism: same seed, same config -> same weights
    out2 = tmp_path / (model + "_b")
    train(TrainConfig(**{**cfg.__dict__, "out": str(out2)}), show_progress=False)
    a = load_checkpoint(out / "last.safetensors", require=())["state_dict"]
    b = load_checkpoint(out2 / "last.safetensors", require=())["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # resume continues from epoch 2 to 3
    s3 = train(TrainConfig(**{**cfg.__dict__, "epochs": 3, "resume": True}), show_progress=False)
    assert s3["epochs_run"] == 3 and s3["steps"] == 3 * (60 // 16)
    reg = Regressor.from_checkpoint(out / "best.safetensors")
    clouds = np.load(tiny_data / "test.npz")["points"]
    p = reg.predict(clouds)
    assert p.shape == (8, 10) and np.all(np.isfinite(p))
    if model == "regpn_plus":
        assert set(np.unique(p[:, [0, 4]])) <= set(range(1, 10))
        pr, rms = reg.predict(clouds[:2], refine=True, return_residual=True)
        assert pr.shape == (2, 10) and np.all(rms >= 0)
    # other point counts are resampled
    assert reg.predict(np.concatenate([clouds, clouds], 1)).shape == (8, 10)
    assert reg.predict(clouds[0]).shape == (10,)


def test_format_table_has_all_rows():
    t = format_table({"a": {"symmetry_acc": 0.5, "cd_median": 0.01}, "b": {"symmetry_acc": 0.9}})
    assert t.count("\n") == 3 and "| a | 0.500" in t


def test_time_budget_stops_training(tiny_data, tmp_path):
    cfg = TrainConfig(model="pointnet_mo", data=str(tiny_data), out=str(tmp_path / "b"), epochs=50, batch=8,
                      threads=1, points=128, time_budget=0.3, model_kwargs=TINY["pointnet_mo"])
    s = train(cfg, show_progress=False)
    assert s["train_seconds"] >= 0.3 and s["epochs_run"] < 50
    hist = json.loads((tmp_path / "b" / "history.json").read_text())
    assert hist[-1]["lr"] < cfg.lr  # cosine over the budget has decayed


def test_augmented_training_with_extra_data(tiny_data, tmp_path):
    base = dict(model="regpn_plus", data=str(tiny_data), epochs=1, batch=16, threads=1, points=128,
                model_kwargs=TINY["regpn_plus"], extra_data=[str(tiny_data)], augment={"clean": 0.3})
    s = train(TrainConfig(out=str(tmp_path / "a"), **base), show_progress=False)
    assert s["steps"] == (2 * 60) // 16  # the extra folder's train split is added
    assert np.isfinite(s["final"]["val_loss"])
    train(TrainConfig(out=str(tmp_path / "b"), **base), show_progress=False)
    a = load_checkpoint(tmp_path / "a" / "last.safetensors", require=())["state_dict"]
    b = load_checkpoint(tmp_path / "b" / "last.safetensors", require=())["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)  # augmentation is seeded
    with pytest.raises(ValueError, match="pool"):
        d = tmp_path / "nopool"
        write_dataset(d, SynthConfig(preset="paper", points=128), n_train=20, n_test=2, seed=0, workers=1,
                      write_ply=False, show_progress=False)
        train(TrainConfig(**{**base, "data": str(d), "extra_data": [], "out": str(tmp_path / "c")}),
              show_progress=False)


@pytest.mark.slow
def test_sigint_leaves_a_checkpoint_that_resumes_exactly(tiny_data, tmp_path):
    """SIGINT during `regpn train`: exit 130, a one-line message, and last.safetensors from which --resume
    reaches the same weights as a run that was never interrupted."""
    import os
    import signal
    import subprocess
    import sys
    import time

    kw = TINY["regpn_plus"]
    out = tmp_path / "run"
    cmd = [sys.executable, "-c", "from regpn.cli import main; main()", "train", "--model", "regpn_plus",
           "--data", str(tiny_data), "--out", str(out), "--batch", "4", "--lr", "3e-3", "--seed", "3",
           "--threads", "1", "--points", "128", "--model-kwargs", json.dumps(kw)]
    target = 12  # epochs of about a second each: the interrupt lands in the second, the runs stay short under load
    proc = subprocess.Popen([*cmd, "--epochs", str(target)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "COLUMNS": "200"})
    t0 = time.time()
    while not (out / "last.safetensors").is_file() and time.time() - t0 < 120 and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "continue with --resume" in err
    ck = load_checkpoint(out / "last.safetensors", require=())
    done = ck["epoch"] + 1  # finished epochs; partial_epoch holds the cut one
    assert "partial_epoch" in ck and 0 < done < target
    r = subprocess.run([*cmd, "--epochs", str(target), "--resume"], capture_output=True, text=True, timeout=480)
    assert r.returncode == 0, r.stderr
    ref = tmp_path / "ref"
    train(TrainConfig(model="regpn_plus", data=str(tiny_data), out=str(ref), epochs=target, batch=4, lr=3e-3,
                      seed=3, threads=1, points=128, model_kwargs=kw), show_progress=False)
    a = load_checkpoint(out / "last.safetensors", require=())
    b = load_checkpoint(ref / "last.safetensors", require=())
    n_train = len(np.load(tiny_data / "train.npz")["params"])
    assert a["step"] == b["step"] == target * (n_train // 4) and "partial_epoch" not in a
    assert all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in b["state_dict"])


def test_resume_from_another_models_checkpoint_is_a_checkpoint_error(tiny_data, tmp_path):
    from regpn.errors import CheckpointError

    base = dict(model="pointnet_mo", data=str(tiny_data), out=str(tmp_path / "r"), epochs=1, batch=16, threads=1,
                points=128, model_kwargs=TINY["pointnet_mo"])
    train(TrainConfig(**base), show_progress=False)
    ck = load_checkpoint(tmp_path / "r" / "last.safetensors", require=())  # training state is plain data
    assert ck["epoch"] == 0 and isinstance(ck["optimizer"]["state"], dict)
    with pytest.raises(CheckpointError, match="does not fit this run's pointnet_mo model") as err:
        train(TrainConfig(**{**base, "epochs": 2, "resume": True, "model_kwargs": {"width": 0.25}}),
              show_progress=False)
    assert "\n" not in str(err.value) and "last.safetensors" in str(err.value)
