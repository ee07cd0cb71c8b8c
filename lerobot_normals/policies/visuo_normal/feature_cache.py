"""Frozen-encoder feature cache: features by dataset frame ``index``, invalidated when anything changes.

Frozen encoders make the same computation every epoch, so caching their output by the frame's
``index`` makes training steps 13-16x faster at batch 32-64 (benchmarks/RESULTS.md). An entry is
valid for one (encoder weights hash, dataset fingerprint) pair and carries a checksum of its input
pixels, so a change of weights, data or augmentation is noticed rather than silently trained on.
"""

from __future__ import annotations

import hashlib
import logging
from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["FrozenFeatureCache", "dataset_fingerprint", "input_signature", "module_fingerprint"]

logger = logging.getLogger("lerobot_normals.policies.visuo_normal.modeling_visuo_normal")


def input_signature(inputs: list[Tensor]) -> Tensor:
    """Per-sample checksum of the encoder inputs, (B, 2) float64: catches data changes and augmentation.

    A plain and a ramp-weighted sum in float64, where a one-pixel change of 1/255 still shows.
    """
    flat = torch.cat([x.reshape(x.shape[0], -1) for x in inputs], dim=1).double()
    ramp = torch.linspace(0.5, 1.5, flat.shape[1], dtype=torch.float64, device=flat.device)
    return torch.stack([flat.sum(1), flat @ ramp], dim=1).cpu()


def module_fingerprint(modules: list[nn.Module]) -> str:
    """Hash of the weights and buffers of ``modules`` (invalidates cached features when they change)."""
    h = hashlib.blake2b(digest_size=16)
    for module in modules:
        for name, tensor in list(module.state_dict().items()):
            h.update(name.encode())
            h.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def dataset_fingerprint(dataset_meta: Any) -> str:
    """Identify the dataset the ``index`` keys refer to (repo, root, size, features, image stats)."""
    if dataset_meta is None:
        return "unknown"
    h = hashlib.blake2b(digest_size=16)
    for attr in ("repo_id", "root", "total_frames", "total_episodes", "fps"):
        h.update(repr(getattr(dataset_meta, attr, None)).encode())
    h.update(repr(sorted((getattr(dataset_meta, "features", None) or {}).keys())).encode())
    stats = getattr(dataset_meta, "stats", None) or {}
    for key in sorted(stats):
        mean = stats[key].get("mean") if isinstance(stats[key], dict) else None
        if mean is not None:
            h.update(torch.as_tensor(mean).double().cpu().numpy().tobytes())
    return h.hexdigest()


class FrozenFeatureCache:
    """Frozen-encoder features by dataset frame ``index`` (CPU memory: about 2 KiB per frame and encoder
    for pooled features; a float16 feature map of ResNet stage 4 at 128 px, 512 x 4 x 4, 16 KiB).

    Valid for one (encoder weights hash, dataset fingerprint) pair. Each entry also stores a checksum of
    its input pixels: an entry whose inputs changed is recomputed, and if that keeps happening (image
    augmentation in the dataset) the cache switches itself off. Every ``verify_every`` hits one cached
    feature is recomputed and compared; a mismatch clears the cache.
    """

    MAX_SIGNATURE_MISMATCHES = 16

    def __init__(self, verify_every: int = 200, store_dtype: torch.dtype = torch.float32):
        self.verify_every = verify_every
        #: float32 for pooled vectors (exact); float16 halves the memory of feature maps, whose relative
        #: rounding (4.9e-4) is below the verification tolerance (1e-3). Values beyond float16's range
        #: are kept in float32.
        self.store_dtype = store_dtype
        self.store: dict[int, tuple[Tensor, Tensor]] = {}
        self.key: tuple[str, str] | None = None
        self.enabled = True
        self.hits = self.misses = self.signature_mismatches = 0
        self._hits_since_verify = 0
        self._weights_token: tuple | None = None

    def clear(self) -> None:
        self.store.clear()
        self._weights_token = None

    def __len__(self) -> int:
        return len(self.store)

    def check_key(self, modules: list[nn.Module], data_fp: str) -> None:
        """Clear the cache if the encoder weights (or the dataset) changed since it was filled."""
        # Cheap change detector: storage pointer + in-place version counter of every weight and buffer
        # (optimizer steps, load_state_dict and .to() all change it); the full hash runs only then.
        token = tuple((t.data_ptr(), t._version) for m in modules for t in (*m.parameters(), *m.buffers()))
        if token == self._weights_token and self.key is not None and self.key[1] == data_fp:
            return
        key = (module_fingerprint(modules), data_fp)
        if key != self.key:
            if self.store:
                logger.info("visuo_normal: encoder weights or dataset changed; feature cache cleared")
            self.store.clear()
            self.key = key
        self._weights_token = token

    def lookup(self, index: list[int], signature: Tensor) -> tuple[list[Tensor | None], list[int]]:
        """Cached features (or None) per sample, and the positions that need encoding."""
        entries = [self.store.get(idx) for idx in index]
        present = [pos for pos, entry in enumerate(entries) if entry is not None]
        same = torch.zeros(len(index), dtype=torch.bool)
        if present:  # one vectorised comparison for the whole batch
            stored = torch.stack([entries[pos][1] for pos in present])
            same[present] = torch.isclose(stored, signature[present], rtol=1e-9, atol=1e-6).all(1)
        found: list[Tensor | None] = []
        todo = []
        for pos, entry in enumerate(entries):
            if entry is not None and same[pos]:
                found.append(entry[0])
                self.hits += 1
                self._hits_since_verify += 1
                continue
            if entry is not None:
                self.signature_mismatches += 1
                if self.signature_mismatches >= self.MAX_SIGNATURE_MISMATCHES and self.enabled:
                    logger.warning(
                        "visuo_normal: inputs for the same frame index keep changing (image augmentation?); "
                        "frozen-feature cache disabled"
                    )
                    self.enabled = False
                    self.clear()
            found.append(None)
            todo.append(pos)
            self.misses += 1
        return found, todo

    def insert(self, index: list[int], signature: Tensor, features: Tensor) -> None:
        if not self.enabled:
            return
        feats = features.detach().cpu()
        if self.store_dtype != feats.dtype and bool((feats.abs() < torch.finfo(self.store_dtype).max).all()):
            feats = feats.to(self.store_dtype)
        for i, idx in enumerate(index):
            self.store[idx] = (feats[i].clone(), signature[i].clone())

    def bytes_per_frame(self) -> float:
        """Memory of one cached entry (features + input checksum), from the entries stored."""
        if not self.store:
            return 0.0
        feat, sig = next(iter(self.store.values()))
        return float(feat.numel() * feat.element_size() + sig.numel() * sig.element_size())

    def due_for_verification(self) -> bool:
        if self.verify_every > 0 and self._hits_since_verify >= self.verify_every:
            self._hits_since_verify = 0
            return True
        return False
