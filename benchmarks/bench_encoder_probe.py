"""Do pretrained encoders see the task? A linear probe of frozen encoder features, against random init.

A behaviour-cloning head can only use what the frozen encoder's pooled 512-d feature carries. This
fits a ridge regression from those features to the expert's action and to the robot state on the
dataset's frames (its strength chosen on held-out training episodes), and reports R^2 on held-out
episodes (the last ``--holdout`` of them), for each
given encoder and for randomly initialised ResNet-18s (the paper's setting) in the same run. The
probe sees the image alone; a feature that tells where the target is predicts the action better.

    .venv/bin/python benchmarks/bench_encoder_probe.py --dataset_root outputs/study/X/data/<d>/dataset \
        --modality rgb --encoder byol=outputs/study/X/pretrain/<d>/byol-rgb/seed0/run/encoder.safetensors

For ``normal`` / ``early``, normals are recomputed from depth (``--fisheye_size 64``: the sim wrist
camera's intrinsics at that resolution, or ``--fovy_deg``).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402


def features(encoder: torch.nn.Module, frames, batch: int = 256) -> np.ndarray:
    encoder.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(frames), batch):
            idx = torch.arange(start, min(start + batch, len(frames)))
            out.append(encoder(frames.batch(idx)).numpy())
    return np.concatenate(out).astype(np.float64)


RIDGE_GRID = (1e0, 1e1, 1e2, 1e3, 1e4, 1e5)


def probe_r2(x: np.ndarray, y: np.ndarray, episodes: np.ndarray, train: np.ndarray) -> tuple[float, float]:
    """(held-out R^2, ridge strength): the strength is chosen on the training episodes' last fifth."""
    fit_eps = np.unique(episodes[train])
    val = np.isin(episodes, fit_eps[-max(1, len(fit_eps) // 5) :]) & train
    best = max(RIDGE_GRID, key=lambda lam: ridge_r2(x[train], y[train], ~val[train], lam))
    return ridge_r2(x, y, train, best), best


def ridge_r2(x: np.ndarray, y: np.ndarray, train: np.ndarray, lam: float) -> float:
    """Mean R^2 over the target dims that vary on the held-out rows, ridge fit on standardised features."""
    mu, sd = x[train].mean(0), x[train].std(0) + 1e-8
    xs = np.concatenate([(x - mu) / sd, np.ones((len(x), 1))], axis=1)
    ym = y[train].mean(0)
    a = xs[train]
    w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (y[train] - ym))
    test = ~train
    pred = xs[test] @ w + ym
    ss_res = ((y[test] - pred) ** 2).sum(0)
    ss_tot = ((y[test] - y[test].mean(0)) ** 2).sum(0)
    varies = ss_tot > 1e-9 * max(float(ss_tot.max()), 1e-12)
    return float(np.mean(1.0 - ss_res[varies] / ss_tot[varies]))


def main() -> None:
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.normals.estimators import NormalEstimationSettings
    from lerobot_normals.policies.visuo_normal.encoders import _load_checkpoint_state_dict, build_resnet18
    from lerobot_normals.ssl.frames import load_frames
    from lerobot_normals.ssl.views import modality_channels

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset_root", required=True)
    p.add_argument("--modality", default="rgb", choices=["rgb", "normal", "early"])
    p.add_argument("--encoder", action="append", default=[], help="label=path/to/encoder.safetensors")
    p.add_argument("--random_seeds", type=int, default=2, help="randomly initialised encoders (the baseline)")
    p.add_argument("--fisheye_size", type=int, default=None, help="sim wrist camera intrinsics at this size")
    p.add_argument("--fovy_deg", type=float, default=None)
    p.add_argument("--holdout", type=float, default=0.2)
    p.add_argument("--max_frames", type=int, default=20000)
    args = p.parse_args()
    if args.random_seeds < 1:
        p.error("--random_seeds must be >= 1: the randomly initialised encoders are the same-run baseline")
    torch.set_num_threads(max(1, os.cpu_count() or 1))

    ds = LeRobotDataset("local/probe", root=args.dataset_root, video_backend="pyav")
    intrinsics = None
    if args.fisheye_size:
        from lerobot_normals.study.train import fisheye_intrinsics

        intrinsics = fisheye_intrinsics(args.fisheye_size)
    needs_normals = modality_channels(args.modality)[1] > 0
    estimation = NormalEstimationSettings("depth", intrinsics=intrinsics, fovy_deg=args.fovy_deg)
    frames = load_frames(
        ds,
        args.modality,
        estimation=estimation if needs_normals else None,
        recompute_normals=needs_normals,
        max_frames=args.max_frames,
        window=2,
    )
    cols = ds.hf_dataset.select_columns(["action", "observation.state"]).with_format("numpy")
    rows = frames.indices.numpy()
    targets = {k: np.stack(cols[k])[rows].astype(np.float64) for k in ("action", "observation.state")}
    episodes = frames.episodes.numpy()
    held = np.unique(episodes)[-max(1, int(round(args.holdout * len(np.unique(episodes))))) :]
    train = ~np.isin(episodes, held)
    print(
        f"{len(frames)} frames, {len(np.unique(episodes))} episodes ({len(held)} held out), "
        f"modality {args.modality}, {frames.image_size[0]} px"
    )

    in_ch = sum(modality_channels(args.modality))
    rows_out = []
    for seed in range(args.random_seeds):
        torch.manual_seed(seed)
        rows_out.append((f"random init (seed {seed})", build_resnet18(in_ch)))
    for spec in args.encoder:
        label, path = spec.split("=", 1) if "=" in spec else (spec, spec)
        rows_out.append((label, build_resnet18(in_ch, _load_checkpoint_state_dict(path), source=path)))
    results = []
    for label, enc in rows_out:
        x = features(enc, frames)
        fits = {k: probe_r2(x, y, episodes, train) for k, y in targets.items()}
        r2 = {k: v[0] for k, v in fits.items()}
        results.append((label, r2, {k: v[1] for k, v in fits.items()}))
    baseline = {k: np.mean([r[k] for lbl, r, _ in results if lbl.startswith("random")]) for k in targets}
    print("| encoder | R^2 action | R^2 state | minus random init (action, state) | ridge (action, state) |")
    print("| --- | --- | --- | --- | --- |")
    for label, r2, lam in results:
        print(
            f"| {label} | {r2['action']:.3f} | {r2['observation.state']:.3f} | "
            f"{r2['action'] - baseline['action']:+.3f}, {r2['observation.state'] - baseline['observation.state']:+.3f} | "
            f"{lam['action']:g}, {lam['observation.state']:g} |"
        )


if __name__ == "__main__":
    main()
