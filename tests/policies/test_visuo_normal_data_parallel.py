"""visuo_normal under data parallelism (DDP, which ``lerobot-train`` gets from ``accelerate launch``).

What must hold: each rank keeps its own frozen-feature cache of the frames it is given (a cache is
per process; entries are keyed by dataset frame ``index`` and checked against the encoder weights,
which DDP keeps equal on every rank); the loss curve of N processes at a global batch B is the one
process curve at batch B; and DDP's per-forward buffer broadcast does not make the cache re-hash the
encoder weights at every step (it did: the frozen trunks' BatchNorm buffers are now left out of DDP's
syncing, see ``VisuoNormalPolicy.__init__``).

The fast test wraps the policy in DDP in a one-process gloo group, in this process. The slow one runs
the real ``lerobot-train`` twice through ``tests.policies.record_train_steps``: under
``accelerate launch --multi_gpu --num_processes 2`` on the CPU (gloo) at batch 4 per rank, and as one
process at batch 8. Why not ``accelerate launch --cpu --num_processes 2``: with ``--cpu``, accelerate
1.16 starts ONE process (its simple launcher; several CPU processes need ``--mpirun_hostfile`` and
MPI), so the run silently trains at batch 4 on one rank. ``--multi_gpu`` starts the ranks with
torchrun, and ``--policy.device=cpu`` makes LeRobot's Accelerator a CPU one, so DDP runs on gloo.
The pair took 13 min on the 2-core VM at load average 10 (2026-12-17; the fast test 14 s of CPU
each): slow-marked.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import lerobot_normals.policies.visuo_normal.feature_cache as feature_cache
from tests.policies.synthetic_data import make_dataset
from tests.policies.visuo_normal_helpers import build, with_deltas

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]


# ---- one process, DDP-wrapped ----------------------------------------------------------------------


@pytest.fixture
def gloo_group(tmp_path: Path):
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'pg'}", rank=0, world_size=1)
    try:
        yield
    finally:
        dist.destroy_process_group()


def _count_full_hashes(monkeypatch) -> list[int]:
    calls = [0]
    real = feature_cache.module_fingerprint

    def counting(modules):
        calls[0] += 1
        return real(modules)

    monkeypatch.setattr(feature_cache, "module_fingerprint", counting)
    return calls


@pytest.mark.parametrize("ignore_frozen_buffers", [True, False])
def test_ddp_serves_the_cache_and_hashes_the_weights_once(
    tiny_dataset, gloo_group, monkeypatch, ignore_frozen_buffers: bool
) -> None:
    """Through DDP's forward the policy's own cache fills and serves; the weights are hashed once for
    three steps. Without the ignore list (the code before the fix) DDP's buffer broadcast bumps the
    frozen BatchNorm buffers' versions and every step re-hashes: the contrast shows what is tested."""
    policy, pre, _ = build(tiny_dataset, fusion="late")
    trunk_buffers = {
        n for n, _ in policy.named_buffers() if n.startswith(("encoder.rgb_", "encoder.normal_"))
    }
    assert trunk_buffers and set(policy._ddp_params_and_buffers_to_ignore) == trunk_buffers
    if not ignore_frozen_buffers:
        del policy._ddp_params_and_buffers_to_ignore
    ddp = torch.nn.parallel.DistributedDataParallel(policy, find_unused_parameters=True)  # as lerobot-train
    calls = _count_full_hashes(monkeypatch)
    ds = with_deltas(tiny_dataset, policy.config)
    batch = pre(torch.utils.data.default_collate([ds[i] for i in range(4)]))
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    ddp.train()
    assert all(not t.training for t in policy.encoder.trunks())  # DDP.train reaches the policy's train()
    for _ in range(3):
        loss, _ = ddp(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    cache = ddp.module.feature_cache
    assert (len(cache), cache.misses, cache.hits) == (4, 4, 8)
    assert calls[0] == (1 if ignore_frozen_buffers else 3)


# ---- two processes, lerobot-train under accelerate launch ------------------------------------------

SMALL = [
    "--policy.dim_model=64",
    "--policy.n_layers=2",
    "--policy.dim_feedforward=128",
    "--policy.late_fusion_hidden_dim=256",
    "--policy.dropout=0.0",  # dropout masks would differ between the runs (one RNG stream per rank)
]
STEPS = 6  # 16 frames at a global batch of 8: 3 epochs, so each rank meets frames it has not cached


def _train(launcher: list[str], batch_size: int, data: Path, out: Path) -> list[list[dict]]:
    """Run lerobot-train (recording each step of each rank); returns the records, by rank."""
    records = out / "records"
    records.mkdir(parents=True)
    args = [
        "--policy.type=visuo_normal",
        "--policy.fusion=late",
        "--policy.freeze_encoder=true",
        "--policy.feature_cache=true",
        "--dataset.repo_id=local/visuo_normal_test",
        f"--dataset.root={data}",
        "--dataset.video_backend=pyav",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--num_workers=0",
        f"--batch_size={batch_size}",
        f"--steps={STEPS}",
        "--save_freq=1000",
        "--log_freq=1",
        "--seed=1",
        f"--output_dir={out / 'run'}",
        *SMALL,
    ]
    env = {
        **os.environ,
        "RECORD_STEPS_DIR": str(records),
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }
    cmd = [*launcher, "-m", "tests.policies.record_train_steps", *args]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, f"{cmd[:8]} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    ranks = sorted(records.glob("rank*.json"))
    return [json.loads(p.read_text()) for p in ranks]


@pytest.mark.slow
@pytest.mark.timeout(3000)
def test_two_processes_train_the_one_process_loss_curve(tmp_path: Path) -> None:
    data = tmp_path / "data"
    make_dataset(data, n_episodes=2, n_frames=8)
    (one,) = _train([sys.executable], 8, data, tmp_path / "one")
    accelerate = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes=2", "--num_machines=1"]
    accelerate += ["--mixed_precision=no", "--dynamo_backend=no", "--main_process_port=29531"]
    ranks = _train(accelerate, 4, data, tmp_path / "two")
    assert len(ranks) == 2 and all(len(r) == STEPS for r in ranks) and len(one) == STEPS
    assert {s["wrapped"] for r in ranks for s in r} == {"DistributedDataParallel"}

    for step, (ref, r0, r1) in enumerate(zip(one, *ranks, strict=True)):
        # the global batch is split between the ranks, in order (accelerate's BatchSamplerShard)
        assert r0["index"] + r1["index"] == ref["index"], step
        # Each rank's loss is the mean over its 4 samples; DDP averages the two ranks' gradients, so the
        # two-rank step is the one-process step up to float32 rounding: the per-sample terms, summed in
        # another order (|rel| <= B eps = 8 x 1.2e-7 per step), carried through STEPS Adam steps (<= 6x),
        # ~6e-6. A wrong feature (another frame's) moves a loss by ~0.1 (batches differ by 0.2-0.4).
        mean = (r0["loss"] + r1["loss"]) / 2
        assert abs(mean - ref["loss"]) <= 1e-5 * abs(ref["loss"]), (step, mean, ref["loss"])

    for rank in ranks:
        seen: set[int] = set()
        for step, rec in enumerate(rank):
            seen |= set(rec["index"])
            # a rank caches exactly the frames it was given, and misses exactly the frames it had not seen
            assert rec["cached_index"] == sorted(seen), step
            assert rec["misses"] == len(seen) and rec["hits"] == 4 * (step + 1) - len(seen), step
        assert rank[-1]["hits"] > 0  # the cache served
        assert rank[-1]["full_hashes"] == 1  # weights hashed once, not at every step (DDP broadcast)
    assert one[-1]["full_hashes"] == 1
