"""Benchmark chapter 1's models: forward+backward images/s at 128 x 128, and the memory a
routing step holds for backward (thesis §3.1.1: capsules need "a substantial allocation of
memory and computational time"; here it is measured, not asserted).

    .venv/bin/python benchmarks/bench_segmentation.py [--size 128] [--batch 2] [--repeats 3] [--threads 2]

Memory is the bytes of the tensors autograd saves for the backward pass (each storage
counted once), which is what grows with capsule types, payload and routing iterations; it
does not depend on the machine. Speed is the best of ``--repeats`` timed steps after one
warm-up, on the CPU threads given.
"""
import argparse
import time

import torch

from thesislib import models, utils
from thesislib.models.capsule_layers import ConvCapsule
from thesislib.tasks.segmentation import MODELS


def saved_bytes(fn) -> int:
    """Bytes autograd saves for backward while ``fn()`` runs, each storage once."""
    seen: dict[int, int] = {}

    def pack(t):
        seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        fn()
    return sum(seen.values())


def images_per_second(model, x, repeats: int) -> float:
    def step():
        model.zero_grad(set_to_none=True)
        model(x).float().mean().backward()
    step()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        best = min(best, time.perf_counter() - start)
    return len(x) / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    utils.seed_everything(0)
    x = torch.randn(args.batch, 3, args.size, args.size)
    print(f"forward+backward at {args.size} x {args.size}, batch {args.batch}, {args.threads} CPU threads")
    print("GFLOPs: convolutions only (2 x MACs); the routing's elementwise work is not counted")
    print(f"{'model':>11} {'params':>8} {'images/s':>9} {'saved for backward':>19} {'GFLOPs fwd':>11}")
    for name in MODELS:
        model = models.create(name).train()
        memory = saved_bytes(lambda: model(x[:1]))
        flops = utils.count_flops(model, x[:1]) / 1e9
        print(f"{name:>11} {utils.count_parameters(model):>8,} {images_per_second(model, x, args.repeats):>9.2f} "
              f"{memory / 2**20:>15.1f} MiB {flops:>11.3f}")
    # One routing step alone: the class-capsule layer of segcaps-pa at full resolution,
    # against a 3 x 3 convolution with the same number of output values.
    print(f"\none layer at {args.size} x {args.size}, batch 1 (memory saved for backward):")
    children = torch.randn(1, 3, 8, args.size, args.size, requires_grad=True)
    for iterations in (1, 2, 3, 5):
        layer = ConvCapsule(3, 8, 6, 8, kernel_size=1, routing="vs", iterations=iterations)
        print(f"  VS routing, 3 -> 6 capsule types, payload 8, {iterations} iteration(s): "
              f"{saved_bytes(lambda: layer(children)) / 2**20:7.1f} MiB")
    conv = torch.nn.Conv2d(24, 48, 3, padding=1)
    flat = torch.randn(1, 24, args.size, args.size, requires_grad=True)
    print(f"  3 x 3 convolution, 24 -> 48 channels (same values in and out): "
          f"{saved_bytes(lambda: conv(flat)) / 2**20:7.1f} MiB")


if __name__ == "__main__":
    main()
