"""Benchmark the fused (deploy-form) YOLOv7 and YOLOv7-tiny forward pass on this CPU (Table 5.4).

Prints, for each model at 640 x 640 (80 classes as released; ``--num-classes 80 1`` adds the
thesis' one-class head), the deploy-form parameters, GFLOPs (FLOPs = 2 x MACs, ``utils.count_flops``),
images/s and achieved GFLOP/s, and the training form's images/s beside it (what
re-parameterisation buys). Batch 1, ``torch.inference_mode``, two warm-up passes, as many
threads as the machine has unless ``--threads`` says otherwise. The figures depend on the
machine and on whatever else runs on it: compare rows of one run only.

    .venv/bin/python -m benchmarks.bench_yolov7 [--models yolov7 yolov7-tiny] [--size 640]
        [--iterations 5] [--num-classes 80 1] [--threads N]
"""
import argparse
import os

import torch

from thesislib import models, utils
from thesislib.metrics.detection import images_per_second


def _row(name: str, num_classes: int, size: int, batch: int, iterations: int) -> None:
    net = models.create(name, num_classes=num_classes).eval()
    train_fps = images_per_second(net, (size, size), batch, iterations, warmup=2, fuse=False)
    fps = images_per_second(net, (size, size), batch, iterations, warmup=2, fuse=True)  # on a copy
    net.fuse()
    params = utils.count_parameters(net)
    flops = utils.count_flops(net.to("meta"), torch.zeros(1, 3, size, size, device="meta"))
    print(f"  {name:<14} {num_classes:>3} cls {params / 1e6:7.2f} M {flops / 1e9:7.1f} GFLOPs "
          f"{fps:7.2f} img/s fused ({fps * flops / 1e9:6.1f} GFLOP/s) {train_fps:7.2f} img/s unfused")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["yolov7", "yolov7-tiny"])
    parser.add_argument("--size", type=int, default=640)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--num-classes", type=int, nargs="+", default=[80],
                        help="80 as released; 1 is the thesis' vehicle-only head")
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"forward pass at {args.size} x {args.size}, batch {args.batch}, {args.threads} threads, "
          f"torch.inference_mode, {args.iterations} timed passes after 2 warm-up passes")
    for name in args.models:
        for num_classes in args.num_classes:
            _row(name, num_classes, args.size, args.batch, args.iterations)


if __name__ == "__main__":
    main()
