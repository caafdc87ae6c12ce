"""Do memory layout or compilation speed up the image encoder on this CPU, computing the same thing?

The encoder convolutions are ~85% of a training step (benchmarks/bench_policy.py), so this times the
ResNet-18-style encoder alone, forward + backward, in three forms with identical weights: eager NCHW
(the baseline), eager ``channels_last``, and ``torch.compile`` (inductor; optional, it compiles for minutes
on 2 cores). Calls are interleaved so other load hits all forms alike; the figure is the best of N.

    python benchmarks/bench_encoder_layouts.py --images 128 --size 58 --repeats 4 [--compile]
"""

from __future__ import annotations

import argparse
import copy
import time

import torch

from tracepolicy.policy.encoder import ImageEncoder

RESNET18_WIDTHS = [64, 128, 256, 512]


def train_call(model: torch.nn.Module, images: torch.Tensor) -> float:
    start = time.perf_counter()
    model.zero_grad(set_to_none=True)
    model(images).sum().backward()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--images", type=int, default=128, help="images per call (batch x obs steps)"
    )
    parser.add_argument("--size", type=int, default=58, help="crop size in pixels")
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compile", action="store_true", help="also time torch.compile")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    base = ImageEncoder(3, RESNET18_WIDTHS, keypoints=32, feature_dim=64)
    images = torch.randn(args.images, 3, args.size, args.size)
    forms = {"eager NCHW (baseline)": (base, images)}
    forms["channels_last"] = (
        copy.deepcopy(base).to(memory_format=torch.channels_last),
        images.contiguous(memory_format=torch.channels_last),
    )
    if args.compile:
        forms["torch.compile"] = (torch.compile(copy.deepcopy(base)), images)

    with torch.no_grad():  # same weights, same function: outputs agree to float rounding
        ref = base(images)
        for name, (model, x) in forms.items():
            diff = (model(x) - ref).abs().max().item()
            if diff > 1e-4:
                raise RuntimeError(f"{name} computes something else (max diff {diff})")
    for name, (model, x) in forms.items():  # warm-up (includes the compile)
        start = time.perf_counter()
        train_call(model, x)
        print(f"warm-up {name}: {time.perf_counter() - start:.1f} s")
    times: dict[str, list[float]] = {name: [] for name in forms}
    for _ in range(args.repeats):
        for name, (model, x) in forms.items():
            times[name].append(train_call(model, x))

    base_s = min(times["eager NCHW (baseline)"])
    print(
        f"\n{args.images} images {args.size}x{args.size}, {args.threads} thread(s), best of {args.repeats}"
    )
    for name, t in times.items():
        print(f"{name:<24} {min(t):7.3f} s/call   x{base_s / min(t):.2f} vs baseline")


if __name__ == "__main__":
    main()
