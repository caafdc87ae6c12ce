"""Do memory layout or compilation speed up the image encoder on this CPU, computing the same thing?

The encoder convolutions are ~85% of a training step (benchmarks/bench_policy.py), so this times the
ResNet-18-style encoder alone, forward + backward, in three forms with identical weights: eager NCHW
(the baseline), eager ``channels_last``, and ``torch.compile`` (inductor; optional, it compiles for minutes
on 2 cores). Calls are interleaved so other load hits all forms alike; the figure is the best of N.

``--inference`` times what an action chunk needs instead: the forward pass alone under inference mode, at
the chunk's batch (2 frames of one camera), adding the TorchScript trace the policy samples with and
``torch.compile`` with inductor's weight freezing (which pre-packs the convolution weights).

    python benchmarks/bench_encoder_layouts.py --images 128 --size 58 --repeats 4 [--compile]
    python benchmarks/bench_encoder_layouts.py --inference --images 2 --size 57 --repeats 30 [--compile]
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


def inference_call(model, images: torch.Tensor) -> float:
    start = time.perf_counter()
    with torch.inference_mode():
        model(images)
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
    parser.add_argument("--inference", action="store_true", help="forward only, inference mode")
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
    if args.inference:
        base.eval()
        with torch.inference_mode():
            forms["TorchScript trace (policy's)"] = (torch.jit.trace(base, (images,)), images)
    if args.compile and args.inference:
        import torch._inductor.config as inductor_config

        inductor_config.freezing = True  # fold and pre-pack weights: inference only
        forms["torch.compile, frozen"] = (torch.compile(copy.deepcopy(base)), images)
    elif args.compile:
        forms["torch.compile"] = (torch.compile(copy.deepcopy(base)), images)
    call = inference_call if args.inference else train_call

    with torch.inference_mode() if args.inference else torch.no_grad():
        ref = base(images)  # same weights, same function: outputs agree to float rounding
        for name, (model, x) in forms.items():
            diff = (model(x) - ref).abs().max().item()
            if diff > 1e-4:
                raise RuntimeError(f"{name} computes something else (max diff {diff})")
    for name, (model, x) in forms.items():  # warm-up (includes the compile)
        start = time.perf_counter()
        call(model, x)
        print(f"warm-up {name}: {time.perf_counter() - start:.1f} s")
    times: dict[str, list[float]] = {name: [] for name in forms}
    for _ in range(args.repeats):
        for name, (model, x) in forms.items():
            times[name].append(call(model, x))

    base_s = min(times["eager NCHW (baseline)"])
    what = "forward, inference mode" if args.inference else "forward + backward"
    print(
        f"\n{args.images} images {args.size}x{args.size}, {what}, {args.threads} thread(s), "
        f"best of {args.repeats}"
    )
    for name, t in times.items():
        print(f"{name:<30} {1e3 * min(t):9.2f} ms/call   x{base_s / min(t):.2f} vs baseline")


if __name__ == "__main__":
    main()
