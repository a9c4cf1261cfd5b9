"""Benchmark chapter 3's depth networks: forward images/s at the thesis' 320×1024 (§4.2.2).

Prints, from one run on the same machine and threads: ``swin-depth-t`` (encoder + decoder),
its Swin-T encoder alone, timm's Swin-T backbone (``forward_features`` at the same size, the
reference implementation), the encoder/timm time ratio (goal ≤ 1.1), and ``densedepth-169``.
The models are timed in turns, ``--repeats`` rounds of ``--iterations`` forward passes,
and each model's best round is reported, so a machine shared with other jobs disturbs the
comparison as little as it can.

    .venv/bin/python -m benchmarks.bench_depth [--size 320 1024] [--threads 2] [--repeats 3]
"""
import argparse
import time

import torch
import torch.nn as nn

from thesislib import models, utils


class _Features(nn.Module):
    """A backbone's ``forward_features`` as its forward, for timing."""

    def __init__(self, backbone: nn.Module):
        super().__init__()
        self.backbone = backbone

    def forward(self, x):
        return self.backbone.forward_features(x)


def _seconds_per_image(net: nn.Module, x: torch.Tensor, iterations: int) -> float:
    start = time.perf_counter()
    for _ in range(iterations):
        net(x)
    return (time.perf_counter() - start) / (iterations * len(x))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs=2, default=(320, 1024), metavar=("H", "W"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    import timm  # the reference implementation; only the benchmark and the tests need it

    torch.set_num_threads(args.threads)
    utils.seed_everything(0)
    size = tuple(args.size)
    swin_depth = models.create("swin-depth-t")
    nets = {
        "swin-depth-t (encoder + decoder)": swin_depth,
        "  its Swin-T encoder (thesislib)": _Features(swin_depth.encoder),
        "  timm Swin-T backbone": _Features(timm.create_model(
            "swin_tiny_patch4_window7_224", pretrained=False, num_classes=0, img_size=size)),
        "densedepth-169": models.create("densedepth-169"),
    }
    x = torch.randn(1, 3, *size)
    best = {name: float("inf") for name in nets}
    with torch.inference_mode():
        for net in nets.values():
            net.eval()(x)  # warm-up: allocations, kernels
        for _ in range(args.repeats):
            for name, net in nets.items():
                best[name] = min(best[name], _seconds_per_image(net, x, args.iterations))
    print(f"forward, batch 1, {size[0]}x{size[1]}, {args.threads} threads, best of {args.repeats} "
          f"rounds of {args.iterations}")
    for name, seconds in best.items():
        print(f"  {name:34s} {1 / seconds:7.2f} images/s  ({seconds * 1e3:7.1f} ms)")
    ratio = best["  its Swin-T encoder (thesislib)"] / best["  timm Swin-T backbone"]
    print(f"  thesislib / timm Swin-T time ratio: {ratio:.2f} (goal <= 1.1)")
    print(f"  parameters: swin-depth-t {utils.count_parameters(swin_depth):,}, densedepth-169 "
          f"{utils.count_parameters(nets['densedepth-169']):,} (DenseDepth reports about 42.6 M)")


if __name__ == "__main__":
    main()
