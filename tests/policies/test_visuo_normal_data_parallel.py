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
each): slow-marked. Two more slow tests run one two-rank ``lerobot-train`` each, for what the loss-curve
test does not reach: the vqbet head, whose VQ-VAE is frozen mid-run, after DDP wrapped the model (2.1
min), and encoders trained end to end, whose BatchNorm sees each rank's own batch (3.0 min for both,
2026-12-18, beside a training cell, load average 4-5).
"""

from __future__ import annotations

import json
import math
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

#: the frozen, cached late-fusion encoders the kitchen study and the README's multi-GPU example use
FROZEN_CACHED = ["--policy.fusion=late", "--policy.freeze_encoder=true", "--policy.feature_cache=true"]
SMALL = [
    *FROZEN_CACHED,
    "--policy.dim_model=64",
    "--policy.n_layers=2",
    "--policy.dim_feedforward=128",
    "--policy.late_fusion_hidden_dim=256",
    "--policy.dropout=0.0",  # dropout masks would differ between the runs (one RNG stream per rank)
]
STEPS = 6  # 16 frames at a global batch of 8: 3 epochs, so each rank meets frames it has not cached


def _train(
    launcher: list[str], batch_size: int, data: Path, out: Path, policy: list[str] = SMALL, steps: int = STEPS
) -> list[list[dict]]:
    """Run lerobot-train (recording each step of each rank); returns the records, by rank."""
    records = out / "records"
    records.mkdir(parents=True)
    args = [
        "--policy.type=visuo_normal",
        "--dataset.repo_id=local/visuo_normal_test",
        f"--dataset.root={data}",
        "--dataset.video_backend=pyav",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--num_workers=0",
        f"--batch_size={batch_size}",
        f"--steps={steps}",
        "--save_freq=1000",
        "--log_freq=1",
        "--seed=1",
        f"--output_dir={out / 'run'}",
        *policy,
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


def _accelerate(port: int) -> list[str]:
    """``accelerate launch`` of two CPU ranks on gloo (the module docstring says why ``--multi_gpu``)."""
    cmd = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes=2", "--num_machines=1"]
    return [*cmd, "--mixed_precision=no", "--dynamo_backend=no", f"--main_process_port={port}"]


@pytest.mark.slow
@pytest.mark.timeout(3000)
def test_two_processes_train_the_one_process_loss_curve(tmp_path: Path) -> None:
    data = tmp_path / "data"
    make_dataset(data, n_episodes=2, n_frames=8)
    (one,) = _train([sys.executable], 8, data, tmp_path / "one")
    ranks = _train(_accelerate(29531), 4, data, tmp_path / "two")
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
        assert r0["state"] == r1["state"], f"step {step}: the ranks' models differ"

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


# ---- the vqbet head under DDP ------------------------------------------------------------------------

#: 2 VQ-VAE steps, then 3 policy steps; the tiny GPT of the vqbet tests (tests/policies/test_visuo_normal_vqbet.py)
VQ_STEPS, VQ_TOTAL = 2, 5
SMALL_VQBET = [
    *FROZEN_CACHED,
    "--policy.head=vqbet",
    "--policy.vqbet_gpt_n_layer=1",
    "--policy.vqbet_gpt_n_head=2",
    "--policy.vqbet_gpt_hidden_dim=32",
    "--policy.vqbet_gpt_output_dim=32",
    "--policy.vqbet_vqvae_embedding_dim=32",
    "--policy.vqbet_vqvae_enc_hidden_dim=32",
    f"--policy.vqbet_n_vqvae_training_steps={VQ_STEPS}",
    "--policy.dropout=0.0",
    "--policy.late_fusion_hidden_dim=256",
]


@pytest.mark.slow
@pytest.mark.timeout(3000)
def test_vqbet_head_under_two_processes(tmp_path: Path) -> None:
    """The vqbet head (the kitchen study's) through both of its phases on two DDP ranks: DDP was built
    over a VQ-VAE that trains in phase 1 and is frozen (requires_grad off) from the first policy step,
    after the wrap; LeRobot's residual VQ syncs its codebook across ranks (``sync_codebook`` is on when a
    process group of more than one exists at construction, as under accelerate) and DDP broadcasts the
    other buffers from rank 0. What must hold: the two ranks switch phase at the same step and hold the
    same model after every step (a digest of every parameter and buffer); from the first policy step on
    the VQ-VAE does not move on either rank (the optimizer keeps its phase-1 moments for it: a zero
    gradient instead of none would still move it through Adam's momentum and weight decay), while the
    rest of the policy trains; every loss is finite. Not a loss-curve comparison with one process: the
    codebook's k-means initialisation samples each rank's own batch."""
    data = tmp_path / "data"
    # the 10-step windows reach past an episode's start there: padded, as LeRobot does
    make_dataset(data, n_episodes=2, n_frames=8)
    ranks = _train(_accelerate(29533), 2, data, tmp_path / "two", policy=SMALL_VQBET, steps=VQ_TOTAL)
    assert len(ranks) == 2 and all(len(r) == VQ_TOTAL for r in ranks)
    assert {s["wrapped"] for r in ranks for s in r} == {"DistributedDataParallel"}
    for step, (r0, r1) in enumerate(zip(*ranks, strict=True)):
        assert r0["state"] == r1["state"], f"step {step}: the ranks' models differ"
        assert r0["discretized"] == r1["discretized"] == (step >= VQ_STEPS - 1), step
        assert r0["vqvae_steps"] == min(step + 1, VQ_STEPS), step
        assert math.isfinite(r0["loss"]) and math.isfinite(r1["loss"]), (step, r0["loss"], r1["loss"])
    for rank in ranks:
        policy_steps = rank[VQ_STEPS:]
        assert all(s["vqvae_frozen"] for s in policy_steps)
        # the VQ-VAE moved in phase 1 and not after its first frozen step
        assert rank[0]["vqvae"] != rank[VQ_STEPS - 1]["vqvae"]
        assert {s["vqvae"] for s in policy_steps} == {rank[VQ_STEPS - 1]["vqvae"]}
        # and the rest of the policy trains in phase 2
        assert len({s["state"] for s in policy_steps}) == len(policy_steps)


# ---- encoders trained end to end under DDP (the vision study's policies) ---------------------------

UNFROZEN = [
    "--policy.fusion=late",
    "--policy.freeze_encoder=false",
    "--policy.feature_cache=false",
    *SMALL[len(FROZEN_CACHED) :],
]


@pytest.mark.slow
@pytest.mark.timeout(3000)
def test_unfrozen_encoders_under_two_processes(tmp_path: Path) -> None:
    """Encoders trained end to end (``freeze_encoder=false``, as the vision study's cells) on two DDP
    ranks: the gradients of both ResNet-18 trunks are averaged over the ranks, so the ranks' parameters
    stay equal after every step while every step changes them; no feature cache is used. Their BatchNorm
    layers normalise with each rank's own batch (no SyncBatchNorm, as in LeRobot's own policies), so
    the running statistics of the ranks differ after a step until DDP's broadcast at the next forward
    copies rank 0's: the whole states are not compared, and the two-rank loss is not the one-process
    loss at the global batch (the frozen test above checks that)."""
    data = tmp_path / "data"
    make_dataset(data, n_episodes=2, n_frames=8)
    ranks = _train(_accelerate(29535), 2, data, tmp_path / "two", policy=UNFROZEN, steps=4)
    assert len(ranks) == 2 and all(len(r) == 4 for r in ranks)
    assert {s["wrapped"] for r in ranks for s in r} == {"DistributedDataParallel"}
    for step, (r0, r1) in enumerate(zip(*ranks, strict=True)):
        assert r0["parameters"] == r1["parameters"], f"step {step}: the ranks' parameters differ"
        assert math.isfinite(r0["loss"]) and math.isfinite(r1["loss"]), (step, r0["loss"], r1["loss"])
        assert r0["entries"] == r1["entries"] == 0  # nothing cached
    assert len({s["parameters"] for s in ranks[0]}) == 4  # every step trains
    # the batch statistics are each rank's: the running statistics differ after a step
    assert any(r0["state"] != r1["state"] for r0, r1 in zip(*ranks, strict=True))
