"""visuo_normal speed beside LeRobot's ACT, in the same run, on the CPU.

    .venv/bin/python benchmarks/bench_policy.py [--size 128] [--seconds 3] [--batch-sizes 8 64] [--threads 1]

1. Inference at 128x128, batch 1, one camera: a full forward (``reset()`` then ``select_action``, i.e.
   a new chunk is predicted) for each fusion mode and for ACT (``pretrained_backbone_weights=None``,
   LeRobot's defaults otherwise), in ms, and the ratio to ACT. Target: ``late`` no slower than ACT.
2. Training steps/s (forward + backward + gradient clipping + the policy's optimizer preset, as
   lerobot-train's update_policy does; in-memory batches) with frozen encoders, with and without the
   frozen-feature cache (warm), and the ratio. Target: >= 10x.
3. Spatial features (``--policy.pooling=spatial_softmax``, stages 3 and 4) against pooled ones, late
   fusion, warm cache: training steps/s and the cache's memory per frame (float16 maps against float32
   vectors), in the same run. ``--skip-spatial`` leaves it out.
4. ``--vision-train``: end-to-end training steps/s of ``--preset=vision``'s rgb policy (encoder trained,
   stage-2 keypoints, 4 px shift) against LeRobot's ACT as the study trains it (random-init backbone,
   chunk 10, LeRobot's defaults otherwise), at the first ``--batch-sizes`` value: what one ACT cell of
   that grid costs against one visuo_normal cell.

The machine is shared and noisy, so the minimum over many calls is the figure compared (median shown).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy

import lerobot_policy_normals  # noqa: F401  (registers visuo_normal)
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy

STATE_DIM, ACTION_DIM = 7, 7


def features(size: int, normals: bool) -> dict[str, PolicyFeature]:
    feats = {
        "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, size, size)),
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
    }
    if normals:
        feats["observation.normal"] = PolicyFeature(FeatureType.VISUAL, (3, size, size))
    return feats


def observation(batch: int, size: int) -> dict[str, torch.Tensor]:
    n = torch.randn(batch, 3, size, size)
    n = n / n.norm(dim=1, keepdim=True)
    return {
        "observation.images.wrist": torch.rand(batch, 3, size, size),
        "observation.normal": n,
        "observation.state": torch.randn(batch, STATE_DIM),
    }


def training_batches(n_batches: int, batch_size: int, size: int) -> list[dict[str, torch.Tensor]]:
    """In-memory training batches: observations, 10-action chunks, and the frame indices the cache keys on."""
    batches = []
    for b in range(n_batches):
        batch = observation(batch_size, size)
        batch["action"] = torch.randn(batch_size, 10, ACTION_DIM)
        batch["action_is_pad"] = torch.zeros(batch_size, 10, dtype=torch.bool)
        batch["index"] = torch.arange(b * batch_size, (b + 1) * batch_size)
        batches.append(batch)
    return batches


def timed_ms(fn, seconds: float, min_calls: int = 10) -> tuple[float, float]:
    """(min, median) wall time per call in ms: the machine is shared, so the minimum is the figure to compare."""
    fn()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < min_calls or time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000)
    return min(times), statistics.median(times)


def visuo_normal(fusion: str, size: int, **kw) -> VisuoNormalPolicy:
    cfg = VisuoNormalConfig(fusion=fusion, device="cpu", push_to_hub=False, **kw)
    cfg.input_features = features(size, normals=fusion != "rgb")
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}
    return VisuoNormalPolicy(cfg)


def act(size: int, chunk: int | None = None) -> ACTPolicy:
    cfg = ACTConfig(device="cpu", push_to_hub=False, pretrained_backbone_weights=None)
    if chunk is not None:
        cfg.chunk_size = cfg.n_action_steps = chunk
    cfg.input_features = features(size, normals=False)
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}
    return ACTPolicy(cfg)


def full_forward_ms(policy, obs: dict[str, torch.Tensor], seconds: float) -> tuple[float, float]:
    policy.eval()

    def step():
        policy.reset()  # empty action queue: select_action predicts a new chunk
        policy.select_action(obs)

    return timed_ms(step, seconds)


def train_steps_per_s(policy: VisuoNormalPolicy, batches: list[dict], seconds: float) -> float:
    """One step as lerobot-train's update_policy does it: forward, backward, clip, optimizer preset step."""
    preset = policy.config.get_optimizer_preset()
    opt = preset.build(policy.get_optim_params())
    policy.train()
    i = 0

    def step():
        nonlocal i
        loss, _ = policy.forward(batches[i % len(batches)])
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), preset.grad_clip_norm)
        opt.step()
        opt.zero_grad()
        i += 1

    for _ in range(len(batches)):  # one epoch: fills the cache when it is on
        step()
    return 1000.0 / timed_ms(step, seconds, min_calls=5)[0]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[8, 64])
    parser.add_argument("--n-frames", type=int, default=128, help="frames per cached epoch")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (1: stable on a shared machine; 0: torch's)",
    )
    parser.add_argument(
        "--keep-denormals",
        action="store_true",
        help="do not flush denormals (random-init ResNets then run several times slower on x86, ACT most)",
    )
    parser.add_argument(
        "--head",
        nargs="*",
        default=[],
        metavar="FIELD=INT",
        help="transformer head fields for every visuo_normal policy, e.g. n_layers=2 dim_feedforward=512",
    )
    parser.add_argument("--skip-spatial", action="store_true", help="leave out section 3")
    parser.add_argument("--vision-train", action="store_true", help="add section 4 (ACT trains slowly)")
    args = parser.parse_args()
    head = {}
    for item in args.head:
        key, sep, value = item.partition("=")
        if not sep or not value.isdigit() or key not in VisuoNormalConfig.__dataclass_fields__:
            parser.error(
                f"--head {item!r}: expected FIELD=INT with a VisuoNormalConfig field, e.g. n_layers=2"
            )
        head[key] = int(value)
    torch.manual_seed(0)
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.keep_denormals:
        torch.set_flush_denormal(True)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch threads "
        f"{torch.get_num_threads()}, torch {torch.__version__}, flush denormals {not args.keep_denormals}, "
        f"head {head or 'default'}"
    )

    obs = observation(1, args.size)
    print(f"\n1) full forward (reset + select_action), batch 1, {args.size}x{args.size}, CPU")
    act_ms, act_med = full_forward_ms(
        act(args.size), {k: v for k, v in obs.items() if k != "observation.normal"}, args.seconds
    )
    print(f"{'policy':<22}{'min ms':>9}{'median':>9}{'min vs ACT':>12}")
    print(f"{'ACT (resnet18, 1 cam)':<22}{act_ms:>9.1f}{act_med:>9.1f}{1.0:>11.2f}x")
    for fusion in ("rgb", "normal", "early", "late"):
        ms, med = full_forward_ms(visuo_normal(fusion, args.size, **head), obs, args.seconds)
        print(f"{'visuo_normal ' + fusion:<22}{ms:>9.1f}{med:>9.1f}{ms / act_ms:>11.2f}x")

    for batch_size in args.batch_sizes:
        n_batches = max(2, args.n_frames // batch_size)
        print(
            f"\n2) training steps/s, late fusion, frozen encoders, batch {batch_size}, {args.size}x{args.size}"
        )
        batches = training_batches(n_batches, batch_size, args.size)
        no_cache = train_steps_per_s(
            visuo_normal("late", args.size, feature_cache=False, **head), batches, args.seconds
        )
        cached_policy = visuo_normal("late", args.size, feature_cache=True, **head)
        cached = train_steps_per_s(cached_policy, batches, args.seconds)
        assert len(cached_policy.feature_cache) == batch_size * n_batches
        print(f"{'re-encode every step':<24}{no_cache:>9.2f} steps/s")
        print(f"{'feature cache (warm)':<24}{cached:>9.2f} steps/s")
        print(f"{'ratio':<24}{cached / no_cache:>9.1f}x")
        if args.skip_spatial:
            continue
        print(
            f"\n3) spatial features vs pooled, late fusion, warm cache, batch {batch_size}, {args.size}x{args.size}"
        )
        print(f"{'pooling':<30}{'steps/s':>9}{'vs avg':>9}{'cache KiB/frame':>17}")
        per_frame = cached_policy.feature_cache.bytes_per_frame() / 1024
        print(f"{'avg (paper)':<30}{cached:>9.2f}{1.0:>8.2f}x{per_frame:>17.1f}")
        for layer in (4, 3):
            spatial = visuo_normal("late", args.size, pooling="spatial_softmax", spatial_layer=layer, **head)
            rate = train_steps_per_s(spatial, batches, args.seconds)
            kib = spatial.feature_cache.bytes_per_frame() / 1024
            label = f"spatial_softmax, stage {layer} {spatial.encoder.raw_shape}"
            print(f"{label:<30}{rate:>9.2f}{rate / cached:>8.2f}x{kib:>17.1f}")
    if args.vision_train:
        vision_train(args.size, args.batch_sizes[0], args.seconds)


def vision_train(size: int, batch_size: int, seconds: float) -> None:
    """Section 4: the vision preset's end-to-end rgb policy against ACT, training steps/s, same run."""
    print(f"\n4) end-to-end training steps/s, batch {batch_size}, {size}x{size}: --preset=vision rgb vs ACT")
    batches = training_batches(2, batch_size, size)
    vision = visuo_normal(
        "rgb",
        size,
        freeze_encoder=False,
        feature_cache=False,
        pooling="spatial_softmax",
        spatial_layer=2,
        random_shift_pad=4,
        optimizer_lr_encoder=1e-4,
    )
    peer = act(size, chunk=10)
    print(f"{'policy':<34}{'params':>9}{'steps/s':>9}{'vs vision rgb':>15}")
    base = None
    for name, policy in (("visuo_normal rgb (vision preset)", vision), ("ACT (random-init backbone)", peer)):
        rate = train_steps_per_s(policy, batches, seconds)
        base = base or rate
        params = sum(p.numel() for p in policy.parameters()) / 1e6
        print(f"{name:<34}{params:>8.1f}M{rate:>9.2f}{rate / base:>14.2f}x")


if __name__ == "__main__":
    main()
