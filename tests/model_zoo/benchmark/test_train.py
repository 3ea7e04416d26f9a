"""Training: the loss goes down, resume continues exactly, augmentation keeps modalities aligned."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from model_zoo.benchmark import (
    AmpPolicy,
    CheckpointError,
    DistEnv,
    TrainConfig,
    TrainingError,
    amp_policy,
    augment_sample,
    build_model,
    train,
)

MODEL = "dmf_mixed_rgb_rgdd"


def _cfg(repo, out, **over):
    base = dict(
        model=MODEL,
        data=str(repo),
        out=out,
        size=(32, 18),
        tiny=True,
        batch_size=4,
        max_steps=3,
        lr=0.05,
        progress=False,
        gain=None,
        hflip=False,
        val_split=None,  # the validation tests below switch it on
    )
    base.update(over)
    return TrainConfig(**base)


class _Stop(Exception):
    pass


def _train_until_step_2(cfg):
    """Train, and stop as a killed run would, right after step 2 (its checkpoint written)."""

    def stop(step, _loss):
        if step == 2:
            raise _Stop

    return train(cfg, on_step=stop)


def test_tiny_run_lowers_the_loss(tiny_repo, tmp_path):
    # one fixed batch, no augmentation, no weight decay: the loss must fall step after step
    res = train(
        _cfg(
            tiny_repo, tmp_path / "run", limit=4, max_steps=6, weight_decay=0.0, schedule="constant"
        )
    )
    assert len(res.losses) == 6
    assert res.losses[-1] < 0.9 * res.losses[0]
    assert (tmp_path / "run" / "model" / "model.safetensors").is_file()
    log = json.loads((tmp_path / "run" / "train_log.json").read_text())
    assert log["steps"] == 6
    assert log["losses"] == res.losses
    import model_zoo

    again = model_zoo.from_pretrained(tmp_path / "run" / "model")
    for k, v in res.model.state_dict().items():
        assert torch.equal(again.state_dict()[k], v), k


def test_resume_continues_from_the_checkpoint(tiny_repo, tmp_path):
    # four steps straight vs. a run killed after step 2 and resumed: on the CPU the
    # weights, the losses, the learning rates and the scheduler's state are identical
    aug = dict(hflip=True, gain=(0.8, 1.2), max_steps=4, checkpoint_every=1)
    full = train(_cfg(tiny_repo, tmp_path / "full", **aug))

    with pytest.raises(_Stop):
        _train_until_step_2(_cfg(tiny_repo, tmp_path / "cut", **aug))
    ckpt = torch.load(tmp_path / "cut" / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["step"] == 2
    assert ckpt["scheduler"]["last_epoch"] == 2
    resumed = train(_cfg(tiny_repo, tmp_path / "cut", resume=True, **aug))
    assert resumed.steps == 4
    assert resumed.losses == full.losses
    for k, v in full.model.state_dict().items():
        assert torch.equal(resumed.model.state_dict()[k], v), k
    logs = [json.loads((tmp_path / r / "train_log.json").read_text()) for r in ("full", "cut")]
    assert logs[1]["lrs"] == logs[0]["lrs"]
    # the poly schedule, lr·(1 − t/T)^0.9 (PolynomialLR's recursive form: last bits differ)
    assert logs[0]["lrs"] == pytest.approx([0.05 * (1 - t / 4) ** 0.9 for t in range(4)], rel=1e-12)
    ends = [
        torch.load(tmp_path / r / "checkpoints" / "last.pt", weights_only=True)
        for r in ("full", "cut")
    ]
    assert ends[1]["scheduler"] == ends[0]["scheduler"]
    assert ends[0]["scheduler"]["last_epoch"] == 4
    assert [g["lr"] for g in ends[1]["optimizer"]["param_groups"]] == [0.0, 0.0]
    assert ends[1]["optimizer"]["param_groups"] == ends[0]["optimizer"]["param_groups"]


def test_resume_refuses_a_schedule_of_another_length(tiny_repo, tmp_path):
    train(_cfg(tiny_repo, tmp_path / "run", max_steps=2))
    with pytest.raises(CheckpointError, match="ends at step 2, this run at step 3"):
        train(_cfg(tiny_repo, tmp_path / "run", max_steps=3, resume=True))


def test_resume_refuses_another_run(tiny_repo, tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        train(_cfg(tiny_repo, tmp_path / "none", resume=True))
    train(_cfg(tiny_repo, tmp_path / "a", max_steps=1))
    with pytest.raises(CheckpointError, match="batch_size"):
        train(_cfg(tiny_repo, tmp_path / "a", max_steps=2, batch_size=2, resume=True))


def test_bad_settings(tiny_repo, tmp_path):
    with pytest.raises(TrainingError, match="batch size"):
        _cfg(tiny_repo, tmp_path, batch_size=0).validated()
    with pytest.raises(TrainingError, match="fewer than the batch size"):
        train(_cfg(tiny_repo, tmp_path / "b", limit=3, batch_size=4))
    from model_zoo.errors import ModelError

    with pytest.raises(ModelError, match="unknown model"):
        _cfg(tiny_repo, tmp_path, model="nope").validated()


def test_resized_copy_trains_exactly_as_full_size_frames(tiny_repo, tmp_path):
    # the copy at 32x18 holds the frames the decoder makes on the fly: same losses, bit for bit
    fly = train(_cfg(tiny_repo, tmp_path / "fly", max_steps=2, cache_resized=False))
    copy = train(_cfg(tiny_repo, tmp_path / "copy", max_steps=2))  # default: on with --size
    assert copy.losses == fly.losses
    logs = [json.loads((tmp_path / r / "train_log.json").read_text()) for r in ("fly", "copy")]
    assert [log["resized_copy"] for log in logs] == [False, True]
    assert not _cfg(tiny_repo, tmp_path, limit=8).uses_resized_copy()  # smoke tests: no copy
    assert not _cfg(tiny_repo, tmp_path, size=None).uses_resized_copy()
    with pytest.raises(TrainingError, match="needs a training size"):
        _cfg(tiny_repo, tmp_path, size=None, cache_resized=True).validated()


def test_augmentation_keeps_modalities_aligned():
    g = torch.Generator().manual_seed(0)
    h, w = 6, 7
    rgb = torch.randint(1, 200, (3, h, w), generator=g, dtype=torch.uint8)
    depth = torch.rand(1, h, w, generator=g) * 30
    rg = (rgb.double() / rgb.double().sum(0, keepdim=True))[:2]
    sample = {
        "rgb": rgb,
        "dense_depth": depth,
        "rgd_d": torch.cat([rg.float(), depth]),
        "mask": (depth[0] > 15).long(),
        "intrinsics": torch.tensor([[50.0, 0, 3.0], [0, 50.0, 3.5], [0, 0, 1]]),
    }
    flipped = 0
    for seed in range(12):
        out = augment_sample(sample, torch.Generator().manual_seed(seed), gain=(0.5, 0.9))
        is_flip = torch.equal(out["dense_depth"], depth.flip(-1))
        assert is_flip or torch.equal(out["dense_depth"], depth)
        flipped += is_flip
        # the mask moves with the depth, rgD's depth with the depth
        assert torch.equal(out["mask"], (out["dense_depth"][0] > 15).long())
        assert torch.equal(out["rgd_d"][2:], out["dense_depth"])
        # rgD's chromaticity is that of the augmented RGB
        x = out["rgb"].double()
        assert torch.allclose(out["rgd_d"][:2].double(), x[:2] / x.sum(0, keepdim=True), atol=1e-6)
        assert out["rgb"].float().mean() < rgb.float().mean()  # the gain darkened it
        # K: one-based origin, column j <-> W-1-j, so cx -> W + 1 - cx
        want_cx = w + 1 - 3.0 if is_flip else 3.0
        assert float(out["intrinsics"][0, 2]) == pytest.approx(want_cx)
    assert 0 < flipped < 12


def test_constant_schedule_keeps_the_lr(tiny_repo, tmp_path):
    train(_cfg(tiny_repo, tmp_path / "run", schedule="constant"))
    log = json.loads((tmp_path / "run" / "train_log.json").read_text())
    assert log["lrs"] == [0.05, 0.05, 0.05]


def test_adamw_first_step_moves_every_weight_by_the_lr(tiny_repo, tmp_path):
    # AdamW's first bias-corrected step is lr * g / (|g| + eps): about lr for every weight
    # with a gradient, whatever the gradient's size (an SGD step would be lr * g)
    cfg = _cfg(
        tiny_repo, tmp_path / "run", optimizer="adamw", lr=0.01, max_steps=1, weight_decay=0.0
    )
    before = {k: v.clone() for k, v in build_model(cfg).state_dict().items()}
    res = train(cfg)
    after = res.model.state_dict()
    moved = (after["head.classifier.weight"] - before["head.classifier.weight"]).abs().flatten()
    assert float(moved.median()) == pytest.approx(0.01, rel=0.02)
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert "exp_avg_sq" in next(iter(ckpt["optimizer"]["state"].values()))
    with pytest.raises(CheckpointError, match="optimizer"):
        train(_cfg(tiny_repo, tmp_path / "run", max_steps=2, resume=True))
    with pytest.raises(TrainingError, match="unknown optimizer"):
        _cfg(tiny_repo, tmp_path, optimizer="lamb").validated()


def test_limited_rows_first_or_spread():
    from model_zoo.benchmark.evaluate import _limited_rows

    assert _limited_rows(10, 3, spread=False) == [0, 1, 2]
    assert _limited_rows(10, 3, spread=True) == [0, 3, 6]
    assert _limited_rows(987, 200, spread=True)[-1] == 982
    assert len(set(_limited_rows(987, 200, spread=True))) == 200
    assert _limited_rows(4, 9, spread=True) == [0, 1, 2, 3]


def test_amp_policy_per_device():
    cuda, cpu = torch.device("cuda", 0), torch.device("cpu")
    off = AmpPolicy(enabled=False, dtype=None, scaler=False)
    # the CPU never autocasts, asked or not
    assert amp_policy(cpu, None) == off
    assert amp_policy(cpu, True) == off
    # CUDA: on by default; bfloat16 needs no loss scaling, float16 does
    bf16 = AmpPolicy(enabled=True, dtype=torch.bfloat16, scaler=False)
    assert amp_policy(cuda, None, bf16_supported=True) == bf16
    assert amp_policy(cuda, True, bf16_supported=True) == bf16
    fp16 = AmpPolicy(enabled=True, dtype=torch.float16, scaler=True)
    assert amp_policy(cuda, None, bf16_supported=False) == fp16
    assert amp_policy(cuda, False, bf16_supported=True) == off


def test_cpu_run_records_full_precision(tiny_repo, tmp_path):
    train(_cfg(tiny_repo, tmp_path / "run", max_steps=1, amp=True, device="cpu"))
    log = json.loads((tmp_path / "run" / "train_log.json").read_text())
    assert log["amp"] is None
    assert log["config"]["amp"] is True  # what was asked, beside what ran
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["scaler"] == {}  # a disabled GradScaler has no state


def test_dist_env():
    assert DistEnv.from_env({}) == DistEnv(0, 1, 0, False)
    env = DistEnv.from_env({"RANK": "1", "WORLD_SIZE": "2", "LOCAL_RANK": "1"})
    assert env.distributed
    assert not env.is_main
    assert env.local_rank == 1
    with pytest.raises(TrainingError, match="torchrun"):
        DistEnv.from_env({"RANK": "2", "WORLD_SIZE": "2"})


def test_ddp_code_path_world_size_one(tiny_repo, tmp_path, monkeypatch):
    # torchrun's variables for one process: gloo group + DistributedDataParallel; the
    # result must equal the plain run's, and the group is torn down afterwards
    import socket

    import torch.distributed as tdist

    # validation on: rank 0 scores and broadcasts its result (to itself here)
    val = dict(val_split="validation", val_every=1, val_limit=2)
    plain = train(_cfg(tiny_repo, tmp_path / "plain", max_steps=2, device="cpu", **val))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {
        "RANK": "0",
        "WORLD_SIZE": "1",
        "LOCAL_RANK": "0",
        "MASTER_ADDR": "127.0.0.1",
        "MASTER_PORT": str(port),
    }
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    assert DistEnv.from_env().distributed
    ddp = train(_cfg(tiny_repo, tmp_path / "ddp", max_steps=2, device="cpu", **val))
    assert not tdist.is_initialized()
    assert ddp.losses == pytest.approx(plain.losses, rel=1e-5)
    assert [e["step"] for e in ddp.validation] == [1, 2]
    assert [e["iou"] for e in ddp.validation] == [e["iou"] for e in plain.validation]
    assert ddp.best_step == plain.best_step
    assert (tmp_path / "ddp" / "model" / "model.safetensors").is_file()
    assert not isinstance(ddp.model, torch.nn.parallel.DistributedDataParallel)


#: Run in a fresh interpreter (as each torchrun rank is): train under torchrun's variables
#: for one process, then print the names of the threads still alive in this process.
_THREADS_AFTER_TRAIN = """
import json, sys
from pathlib import Path
from model_zoo.benchmark import TrainConfig, train
cfg = json.loads(sys.argv[1])
train(TrainConfig(**{**cfg, "out": Path(cfg["out"]), "size": tuple(cfg["size"])}))
print(json.dumps([(t / "comm").read_text().strip() for t in Path("/proc/self/task").iterdir()]))
"""


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc")
def test_ddp_run_leaves_no_gloo_thread(tiny_repo, tmp_path):
    # The cause of rank 1's SIGABRT under load: DDP's construction imports torch._dynamo,
    # which (through torch.distributed.nn.functional's default arguments) held the live
    # group, so destroy_process_group left the gloo backend and its worker threads running
    # to interpreter exit; a worker releasing the last broadcast's tensors during
    # finalisation took the GIL and aborted. Once train() returns, no gloo thread is left.
    import os
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {
        **os.environ,
        **{"RANK": "0", "WORLD_SIZE": "1", "LOCAL_RANK": "0"},
        **{"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)},
    }
    cfg = dict(
        model=MODEL,
        data=str(tiny_repo),
        out=str(tmp_path / "ddp"),
        size=[32, 18],
        tiny=True,
        batch_size=4,
        max_steps=2,
        progress=False,
        gain=None,
        hflip=False,
        device="cpu",
        val_split="validation",
        val_every=1,
        val_limit=2,
    )
    cmd = [sys.executable, "-c", _THREADS_AFTER_TRAIN, json.dumps(cfg)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    threads = json.loads(res.stdout.strip().splitlines()[-1])
    assert threads  # the main thread at least
    assert [t for t in threads if "gloo" in t] == []


@pytest.mark.slow
def test_torchrun_two_processes(tiny_repo, tmp_path):
    # the unchanged `tomd train` command under torchrun with 2 CPU processes (gloo):
    # both ranks train (DDP keeps their weights identical), rank 0 writes the model
    import subprocess
    import sys

    out = tmp_path / "ddp2"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "model_zoo.cli",
        "train",
        MODEL,
        str(tiny_repo),
        "--out",
        str(out),
        "--size",
        "32x18",
        "--tiny",
        "--batch-size",
        "4",
        "--max-steps",
        "3",
        "--lr",
        "0.05",
        "--device",
        "cpu",
        "--quiet",
        # rank 0 validates while rank 1 waits; both stop together (patience 1: at step 3 at
        # the latest, where the run ends anyway)
        "--val-every",
        "2",
        "--val-limit",
        "3",
        "--patience",
        "1",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    log = json.loads((out / "train_log.json").read_text())
    assert log["world_size"] == 2
    assert log["steps"] == 3
    assert all(torch.isfinite(torch.tensor(log["losses"])))
    assert [e["step"] for e in log["validation"]] == [2, 3]
    assert all(e["frames"]["overall"] == 3 for e in log["validation"])
    assert log["best_step"] in (2, 3)
    assert f"best: step {log['best_step']} of 3, validation IoU %" in res.stdout
    import model_zoo

    model = model_zoo.from_pretrained(out / "model")
    assert sum(p.numel() for p in model.parameters()) > 0
    assert json.loads((out / "model" / "training.json").read_text())["step"] == log["best_step"]
    assert (out / "model_last" / "model.safetensors").is_file()
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))  # rank 0's only


def test_which_runs_start_from_imagenet_weights(tmp_path):
    def cfg(model=MODEL, **over):
        return TrainConfig(model=model, data="unused", out=tmp_path, **over)

    # the paper's full-size DMF: on; tiny variants and OFF-Net (no MiT weights): off
    assert cfg().wants_pretrained_backbone()
    assert cfg(model="dmf_cross_rgb_dd_catf2").wants_pretrained_backbone()
    assert not cfg(tiny=True).wants_pretrained_backbone()
    assert not cfg(model="offnet_rgb_dd").wants_pretrained_backbone()
    assert not cfg(pretrained_backbone=False).wants_pretrained_backbone()
    assert cfg(tiny=True, pretrained_backbone=True).wants_pretrained_backbone()
    assert cfg(tiny=True, backbone_weights=tmp_path / "w.pth").wants_pretrained_backbone()
    with pytest.raises(TrainingError, match="switched off"):
        cfg(pretrained_backbone=False, backbone_weights=tmp_path / "w.pth").validated()
    with pytest.raises(TrainingError, match="no backbone with ImageNet weights"):
        build_model(cfg(model="offnet_rgb_dd", tiny=True, pretrained_backbone=True))
    assert build_model(cfg(tiny=True)).backbone_init == "random"


def test_random_crops_keep_modalities_and_intrinsics_aligned():
    g = torch.Generator().manual_seed(1)
    h, w = 36, 64
    depth = torch.rand(1, h, w, generator=g) * 30
    sample = {
        "rgb": torch.randint(1, 200, (3, h, w), generator=g, dtype=torch.uint8),
        "dense_depth": depth,
        "mask": (depth[0] > 15).long(),
        "intrinsics": torch.tensor([[50.0, 0, 32.0], [0, 50.0, 18.0], [0, 0, 1]]),
    }
    corners = set()
    for seed in range(10):
        out = augment_sample(
            sample, torch.Generator().manual_seed(seed), hflip=False, gain=None, crop=(16, 12)
        )
        assert out["rgb"].shape == (3, 12, 16)
        assert out["mask"].shape == (12, 16)
        # find the window: the crop of the depth is a block of the original
        cx = float(out["intrinsics"][0, 2])
        cy = float(out["intrinsics"][1, 2])
        x0, y0 = round(32.0 - cx), round(18.0 - cy)
        assert torch.equal(out["dense_depth"], depth[..., y0 : y0 + 12, x0 : x0 + 16])
        assert torch.equal(out["mask"], (out["dense_depth"][0] > 15).long())
        corners.add((x0, y0))
    assert len(corners) > 5  # the window moves
    # a crop larger than the frame keeps the whole frame
    whole = augment_sample(sample, torch.Generator(), hflip=False, gain=None, crop=(100, 100))
    assert torch.equal(whole["dense_depth"], depth)


def test_crop_larger_than_the_training_size_is_refused(tiny_repo, tmp_path):
    with pytest.raises(TrainingError, match="larger than the training size"):
        _cfg(tiny_repo, tmp_path, size=(32, 18), crop=(40, 18)).validated()


def test_crop_max_ratio_redraws_crops_of_one_class():
    # a frame whose trail is one small corner: plain crops are almost all background
    h, w = 40, 80
    mask = torch.zeros(h, w, dtype=torch.long)
    mask[28:, 60:] = 1
    sample = {"rgb": torch.zeros(3, h, w, dtype=torch.uint8), "mask": mask}

    def trail_share(ratio):
        shares = []
        for seed in range(40):
            g = torch.Generator().manual_seed(seed)
            out = augment_sample(
                sample, g, hflip=False, gain=None, crop=(20, 12), crop_max_ratio=ratio
            )
            shares.append(float(out["mask"].float().mean()))
        return shares

    plain, balanced = trail_share(None), trail_share(0.75)
    assert sum(s > 0 for s in plain) < 12  # most plain crops miss the corner
    assert sum(0.25 <= s <= 0.75 for s in balanced) > 3 * sum(0.25 <= s <= 0.75 for s in plain)


# -- validation while training ------------------------------------------------------------

#: One backbone: half the cost of MODEL for the validation tests.
SMALL = "dmf_none_rgb_rgb"


def _val_cfg(repo, out, **over):
    base = dict(model=SMALL, limit=4, lr=0.05, schedule="constant", val_split="auto", val_every=1)
    base.update(over)
    return _cfg(repo, out, **base)


def _state(folder):
    import model_zoo

    return model_zoo.from_pretrained(folder).state_dict()


def _same_weights(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _first_argmax(entries):
    scored = [e for e in entries if e["iou"]["overall"] is not None]
    best = max(e["iou"]["overall"] for e in scored)
    return next(e["step"] for e in scored if e["iou"]["overall"] == best)


def _scored_like_evaluate(folder, repo):
    # `tomd evaluate --weights folder --split validation --size 32x18`, batched as training is
    import model_zoo
    from model_zoo.benchmark import evaluate_model

    model = model_zoo.from_pretrained(folder)
    res = evaluate_model(
        model, repo, split="validation", input_size=(32, 18), batch_size=4, progress=False
    )
    by = res["by_illumination"]
    iou = {k: by[k]["iou"] if k in by else None for k in ("low", "medium", "high")}
    frames = {k: by[k]["frames"] if k in by else 0 for k in ("low", "medium", "high")}
    iou["overall"], frames["overall"] = res["overall"]["iou"], res["overall"]["frames"]
    return model, iou, frames


def _mean_val_loss(model, repo):
    # cross-entropy per labelled pixel of the logits upsampled to the stored masks, from scratch
    import torch.nn.functional as F

    from tomd_datasets.dataset import load

    native = load(repo, "annotated", split="validation", modalities=())
    view = load(repo, "annotated", split="validation", size=(32, 18), modalities=("rgb",))
    total, pixels = 0.0, 0
    with torch.inference_mode():
        for i in range(len(native)):
            mask = native[i]["mask"].long()[None]
            logits = model.eval()({"rgb": view[i]["rgb"][None]})
            up = F.interpolate(logits, size=mask.shape[-2:], mode="bilinear", align_corners=False)
            total += float(F.cross_entropy(up, mask, ignore_index=-100, reduction="sum"))
            pixels += int((mask != -100).sum())
    return total / pixels


def test_validation_curves_and_the_best_model(tiny_repo, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "run"
    # the whole split: training and validation read their resized copies at 32x18, while
    # `tomd evaluate` below decodes and resizes full frames: the same tensors, the same scores
    res = train(_val_cfg(tiny_repo, out, max_steps=3, limit=None))
    log = json.loads((out / "train_log.json").read_text())
    assert log["resized_copy"] is True
    assert log["config"]["val_split"] == "validation"  # "auto" resolved
    entries = log["validation"]
    assert [e["step"] for e in entries] == [1, 2, 3]
    assert entries == res.validation
    # the best step is the (first) argmax of the logged curve, everywhere it is recorded
    best = _first_argmax(entries)
    assert log["best_step"] == res.best_step == best
    assert log["best_iou"] == res.best_iou == entries[best - 1]["iou"]["overall"]
    assert log["stopped_early"] is False
    assert not res.stopped_early
    assert json.loads((out / "model" / "training.json").read_text())["step"] == best
    assert json.loads((out / "model_last" / "training.json").read_text())["step"] == 3
    assert (res.model_dir, res.last_dir) == (out / "model", out / "model_last")
    # the logged figures are `tomd evaluate`'s on the saved weights: best and last
    model, iou, frames = _scored_like_evaluate(out / "model", tiny_repo)
    assert iou == entries[best - 1]["iou"]
    assert frames == entries[best - 1]["frames"]
    assert sum(frames[k] for k in ("low", "medium", "high")) == frames["overall"] == 9
    last, iou, frames = _scored_like_evaluate(out / "model_last", tiny_repo)
    assert iou == entries[-1]["iou"]
    assert frames == entries[-1]["frames"]
    assert entries[-1]["loss"] == pytest.approx(_mean_val_loss(last, tiny_repo), rel=1e-5)
    # TrainResult.model is OUT/model; OUT/model_last differs from it unless the best is last
    assert _same_weights(res.model.state_dict(), model.state_dict())
    assert _same_weights(model.state_dict(), last.state_dict()) == (best == 3)
    # TensorBoard holds the same curves
    acc = EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    levels = ("low", "medium", "high", "overall")
    assert {"train/loss", "train/lr", "val/loss", *(f"val/iou_{k}" for k in levels)} <= tags
    loss = acc.Scalars("train/loss")
    assert [e.step for e in loss] == [1, 2, 3]
    assert [e.value for e in loss] == pytest.approx(res.losses, rel=1e-6)
    assert [e.value for e in acc.Scalars("train/lr")] == pytest.approx([0.05] * 3)
    val = acc.Scalars("val/iou_overall")
    assert [(e.step, e.value) for e in val] == [
        (e["step"], pytest.approx(e["iou"]["overall"], abs=1e-7)) for e in entries
    ]
    assert [e.value for e in acc.Scalars("val/loss")] == pytest.approx(
        [e["loss"] for e in entries], rel=1e-6
    )
    # the picture
    png = (out / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    assert img.shape[1] > img.shape[0] > 100


def _stop_step(entries, patience):
    best, stale = None, 0
    for e in entries:
        iou = e["iou"]["overall"]
        if iou is not None and (best is None or iou > best):
            best, stale = iou, 0
        else:
            stale += 1
        if stale >= patience:
            return e["step"]
    return None


def test_patience_stops_early_and_resume_keeps_the_history(tiny_repo, tmp_path):
    # three validation frames per step; once two evaluations in a row bring no better
    # IoU the run stops, long before its 8 steps (the tiny model soon predicts no trail)
    over = dict(max_steps=8, val_limit=3, patience=2, checkpoint_every=1)
    full = train(_val_cfg(tiny_repo, tmp_path / "full", **over))
    assert full.stopped_early
    assert full.steps == _stop_step(full.validation, 2) < 8
    assert [e["step"] for e in full.validation] == list(range(1, full.steps + 1))
    assert all(e["frames"]["overall"] == 3 for e in full.validation)
    assert full.best_step == _first_argmax(full.validation) < full.steps
    log = json.loads((tmp_path / "full" / "train_log.json").read_text())
    assert log["stopped_early"] is True
    assert log["steps"] == full.steps
    assert not _same_weights(_state(full.model_dir), _state(full.last_dir))

    with pytest.raises(_Stop):
        _train_until_step_2(_val_cfg(tiny_repo, tmp_path / "cut", **over))
    ckpt = torch.load(tmp_path / "cut" / "checkpoints" / "last.pt", weights_only=True)
    assert [e["step"] for e in ckpt["validation"]] == [1, 2]
    assert ckpt["best_step"] is not None
    resumed = train(_val_cfg(tiny_repo, tmp_path / "cut", resume=True, **over))
    assert resumed.validation == full.validation
    assert (resumed.steps, resumed.best_step, resumed.best_iou, resumed.stopped_early) == (
        full.steps,
        full.best_step,
        full.best_iou,
        True,
    )
    assert resumed.losses == full.losses
    assert _same_weights(_state(resumed.model_dir), _state(full.model_dir))
    assert _same_weights(_state(resumed.last_dir), _state(full.last_dir))
    # resuming a run that patience stopped trains no further
    again = train(_val_cfg(tiny_repo, tmp_path / "cut", resume=True, **over))
    assert (again.steps, again.validation) == (full.steps, full.validation)


def test_without_validation_the_model_is_the_last(tiny_repo, tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # not installed
    res = train(_val_cfg(tiny_repo, tmp_path / "a", max_steps=1, val_split=None))
    err = capsys.readouterr().err
    assert err.count("TensorBoard events skipped") == 1
    assert "pip install 'tomd-datasets[tensorboard]'" in err
    assert "--no-tensorboard" in err
    assert not (tmp_path / "a" / "tensorboard").exists()
    assert (res.best_step, res.best_iou, res.validation, res.last_dir) == (None, None, [], None)
    assert not (tmp_path / "a" / "model_last").exists()
    about = json.loads((tmp_path / "a" / "model" / "training.json").read_text())
    assert (about["step"], about["selected_by"], about["validation"]) == (1, "last step", None)
    log = json.loads((tmp_path / "a" / "train_log.json").read_text())
    assert (log["validation"], log["best_step"], log["stopped_early"]) == ([], None, False)
    assert (tmp_path / "a" / "curves.png").is_file()  # the loss alone
    # --no-tensorboard: not a word
    train(_val_cfg(tiny_repo, tmp_path / "b", max_steps=1, val_split=None, tensorboard=False))
    assert "TensorBoard" not in capsys.readouterr().err


@pytest.mark.parametrize(
    ("over", "match"),
    [
        (dict(val_every=0), "val every must be at least 1"),
        (dict(val_limit=0), "val limit must be at least 1"),
        (dict(patience=-1), "patience must be at least 1"),
        (dict(patience=0), "patience must be at least 1"),
        (dict(patience=3, val_split=None), "patience needs validation"),
        (dict(val_split="nope"), r"has no split 'nope' to validate on \(it has \["),
    ],
)
def test_bad_validation_settings(tiny_repo, tmp_path, over, match):
    with pytest.raises(TrainingError, match=match) as err:
        train(_val_cfg(tiny_repo, tmp_path / "x", **over))
    assert "\n" not in str(err.value)
    assert not (tmp_path / "x").exists()  # refused before anything was written


def test_checkpoints_of_the_previous_version_are_refused(tiny_repo, tmp_path):
    from model_zoo.benchmark._checkpoint import CHECKPOINT_VERSION, load_checkpoint

    assert CHECKPOINT_VERSION == 3
    path = tmp_path / "last.pt"
    torch.save({"version": 2, "config": {}}, path)
    with pytest.raises(CheckpointError, match="version 2, this release writes 3; start the run"):
        load_checkpoint(path, _cfg(tiny_repo, tmp_path))


def test_train_cli_validation_flags(tiny_repo, tmp_path, capsys):
    from model_zoo.cli import _train_summary, build_parser, main

    parse = build_parser().parse_args
    base = ["train", SMALL, str(tiny_repo), "--out", str(tmp_path)]
    args = parse(base)
    assert (args.val_split, args.val_every, args.val_limit, args.patience) == ("auto", *[None] * 3)
    assert not args.no_tensorboard
    flags = ["--val-split", "none", "--val-every", "5", "--val-limit", "2", "--patience", "4"]
    args = parse([*base, *flags, "--no-tensorboard"])
    assert (args.val_split, args.val_every, args.val_limit, args.patience) == (None, 5, 2, 4)
    assert args.no_tensorboard
    assert parse([*base, "--val-split", "test_low"]).val_split == "test_low"
    # bad values: one line naming the cause, exit status 2
    assert main([*base, "--val-every", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "tomd train: error: val every must be at least 1 optimiser step, got 0"
    assert main([*base, "--patience", "-2", "--quiet"]) == 2
    assert "patience must be at least 1 evaluation, got -2" in capsys.readouterr().err
    # the end of the run: the best step and its IoU per level
    from model_zoo.benchmark import TrainResult

    entry = {
        "step": 4,
        "loss": 0.5,
        "iou": {"low": 0.25, "medium": None, "high": 0.5, "overall": 0.3},
        "frames": {"low": 2, "medium": 0, "high": 1, "overall": 3},
    }
    res = TrainResult(None, [0.7, 0.6], 6, tmp_path, tmp_path / "model", 3.0)
    res.best_step, res.best_iou, res.validation = 4, 0.3, [entry]
    res.stopped_early, res.last_dir = True, tmp_path / "model_last"
    text = _train_summary(SMALL, res)
    assert "6 steps (stopped early" in text
    assert (
        "best: step 4 of 6, validation IoU % low 25.0 / medium - / high 50.0 / overall 30.0" in text
    )


def test_training_curves_figure(tmp_path):
    from model_zoo.benchmark import BenchmarkError, figures

    entries = [
        {"step": 2, "loss": 0.6, "iou": {"low": None, "medium": 0.2, "high": 0.1, "overall": 0.15}},
        {
            "step": 4,
            "loss": None,
            "iou": {"low": None, "medium": 0.4, "high": 0.3, "overall": 0.35},
        },
    ]
    for name, validation, best in (("val", entries, 4), ("none", [], None)):
        p = figures.training_curves(
            tmp_path / f"{name}.png", [0.7, 0.65, 0.5, 0.45], validation, best_step=best
        )
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(BenchmarkError, match="no iou"):
        figures.training_curves(tmp_path / "bad.png", [0.5], [{"step": 1, "loss": 0.4}])


def test_train_cli_recipes_fill_what_the_command_line_leaves_out(tmp_path):
    from model_zoo._train_args import apply_recipe as _apply_recipe
    from model_zoo.cli import build_parser
    from model_zoo.recipes import CPU_RECIPE, PAPER_RECIPE

    parse = build_parser().parse_args
    base = ["train", SMALL, "repo", "--out", str(tmp_path)]
    paper = parse(base)
    _apply_recipe(paper)
    assert (paper.optimizer, paper.lr, paper.batch_size, paper.tiny) == ("sgd", 0.001, 40, False)
    assert (paper.weight_decay, paper.schedule, paper.crop) == (1e-4, "poly", None)
    assert paper.dice_weight == 0.0
    cpu = parse([*base, "--recipe", "cpu", "--lr", "0.01", "--crop", "64x32"])
    _apply_recipe(cpu)
    assert (cpu.optimizer, cpu.batch_size, cpu.tiny, cpu.dice_weight) == ("adamw", 8, True, 1.0)
    assert (cpu.lr, cpu.crop) == (0.01, (64, 32))  # given on the command line: kept
    # the recipe's settings are TrainConfig fields and make a valid config
    for recipe in (PAPER_RECIPE, CPU_RECIPE):
        TrainConfig(model=SMALL, data="repo", out=tmp_path, **recipe.settings()).validated()


def test_dice_term_of_the_loss():
    import torch.nn.functional as F

    from model_zoo.benchmark._optim import dice_loss, segmentation_loss
    from model_zoo.benchmark.metrics import IGNORE_INDEX

    mask = torch.tensor([[[0, 1], [1, IGNORE_INDEX]]])
    sure = torch.stack([(mask != 1).float(), (mask == 1).float()], 1) * 40.0 - 20.0
    # confident and right: Dice ~ 0 (the +1 smoothing aside); confident and wrong: ~ 1
    assert float(dice_loss(sure, mask)) == pytest.approx(0.0, abs=1e-6)
    # (one background pixel called trail: Σp = 1, Σt = 2, Σpt = 0)
    assert float(dice_loss(-sure, mask)) == pytest.approx(1.0 - 1.0 / 4.0, abs=1e-6)
    # the ignored pixel does not count, whatever the logits say there
    other = sure.clone()
    other[0, :, 1, 1] = torch.tensor([-20.0, 20.0])
    assert float(dice_loss(other, mask)) == pytest.approx(float(dice_loss(sure, mask)))
    logits = torch.randn(2, 2, 3, 4, generator=torch.Generator().manual_seed(0))
    target = torch.randint(0, 2, (2, 3, 4), generator=torch.Generator().manual_seed(1))
    ce = F.cross_entropy(logits, target)
    assert torch.equal(segmentation_loss(logits, target), ce)
    both = segmentation_loss(logits, target, dice_weight=0.5)
    assert float(both) == pytest.approx(float(ce + 0.5 * dice_loss(logits, target)))
