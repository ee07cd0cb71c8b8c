"""Run LeRobot's ``lerobot-train`` (its own ``main``), recording every step of every rank to JSON.

Used by the data-parallel test: ``accelerate launch ... -m tests.policies.record_train_steps <args>`` or
``python -m tests.policies.record_train_steps <args>``, with ``RECORD_STEPS_DIR`` naming the folder
that gets ``rank<N>.json``. LeRobot logs the loss with 3 decimals and only on the main rank, so the
test cannot compare loss curves from the log; this wraps ``update_policy`` (the step function
``train`` calls) and records, per step and rank: the rank's loss (full precision), the batch's frame
``index`` values, the policy's feature-cache counters (hits, misses, entries, full weight hashes), and
digests of the policy's parameters and of its whole state (with the buffers) after the step, with, for the vqbet
head, its VQ-VAE's own digest and phase, so a test can check that the ranks hold the same model and
that a frozen VQ-VAE stays put. Nothing else changes: the arguments are lerobot-train's own.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import lerobot.scripts.lerobot_train as lerobot_train
import torch

import lerobot_normals.policies.visuo_normal.feature_cache as feature_cache

RECORDS: list[dict] = []
FULL_HASHES = [0]


def _counting_fingerprint(modules):
    FULL_HASHES[0] += 1
    return _module_fingerprint(modules)


_module_fingerprint = feature_cache.module_fingerprint
feature_cache.module_fingerprint = _counting_fingerprint
_update_policy = lerobot_train.update_policy


def _digest(module, parameters_only: bool = False) -> str:
    """SHA-256 over ``module``'s state dict, or its parameters alone (names, dtypes, shapes and bytes,
    in order)."""
    h = hashlib.sha256()
    items = module.named_parameters() if parameters_only else module.state_dict().items()
    for name, t in items:
        t = t.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _recording_update_policy(train_metrics, policy, batch, *args, **kwargs):
    out = _update_policy(train_metrics, policy, batch, *args, **kwargs)
    inner = getattr(policy, "module", policy)  # DDP (accelerate's prepare) wraps the policy
    cache = inner.feature_cache
    RECORDS.append(
        {
            "loss": float(train_metrics.loss.val),
            "index": [int(i) for i in batch["index"].reshape(-1).tolist()],
            "hits": cache.hits,
            "misses": cache.misses,
            "entries": len(cache),
            "cached_index": sorted(cache.store),
            "full_hashes": FULL_HASHES[0],
            "wrapped": type(policy).__name__,
            "state": _digest(inner),
            "parameters": _digest(inner, parameters_only=True),
            **_vqvae_record(inner.head),
        }
    )
    return out


def _vqvae_record(head) -> dict:
    if not hasattr(head, "vqvae"):
        return {}
    return {
        "vqvae": _digest(head.vqvae),
        "discretized": head.discretized,
        "vqvae_steps": int(head.vqvae_steps),
        "vqvae_frozen": not any(p.requires_grad for p in head.vqvae.parameters()),
    }


lerobot_train.update_policy = _recording_update_policy


def main() -> None:
    out = Path(os.environ["RECORD_STEPS_DIR"])
    lerobot_train.main()
    rank = int(os.environ.get("RANK", "0"))
    (out / f"rank{rank}.json").write_text(json.dumps(RECORDS))
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        # Under torchrun on gloo (CPU), ranks that had returned from lerobot-train's main (the process
        # group destroyed by accelerate's end_training) were seen to stall in interpreter shutdown, with
        # no Python frame left (faulthandler): in one of three runs for more than 6 min, until killed; in
        # another for more than 20 s; the third exited at once (torch 2.11, accelerate 1.16, LeRobot 0.6.1,
        # the loaded VM, 2026-12-17; cause not found). The records are written: leave without the shutdown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


if __name__ == "__main__":
    main()
