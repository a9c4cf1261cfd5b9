"""Benchmark the fused YOLOv5 forward pass on this CPU, with torchvision's ResNet-50 as a yardstick.

Prints images/s and achieved GFLOP/s (FLOPs = 2 x MACs, ``utils.count_flops``) of the fused
``yolov5s`` (1 class, as the chapter trains it) at 640 x 640 and at the chapter's
128 x 416, and of ResNet-50 at 224 x 224 measured in the same run: GFLOP/s of the two
networks on the same machine say how well YOLOv5's many small convolutions use the CPU.
(ultralytics' pip package is no reference: its yolov5s.yaml builds an anchor-free variant.)

    .venv/bin/python -m benchmarks.bench_detector [--model yolov5s] [--batch 1] [--iterations 10] [--threads 2]
"""
import argparse

import torch

from thesislib import models, utils
from thesislib.metrics.detection import images_per_second


def _row(label: str, model: torch.nn.Module, size: tuple[int, int], batch: int, iterations: int) -> None:
    net = model.eval()
    if hasattr(net, "fuse"):
        net.fuse()
    flops = utils.count_flops(net, torch.zeros(1, 3, *size))
    fps = images_per_second(net, size, batch, iterations, warmup=2, fuse=False)
    print(f"  {label:<28} {size[0]:>4} x {size[1]:<4} {flops / 1e9:7.2f} GFLOPs/img "
          f"{fps:8.2f} img/s {fps * flops / 1e9:8.1f} GFLOP/s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="yolov5s")
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    import torchvision  # the yardstick only; the library does not need it

    print(f"forward pass, batch {args.batch}, {args.threads} threads, torch.inference_mode, fused BN")
    for size in ((640, 640), (128, 416)):
        _row(f"{args.model} (fused, 1 class)", models.create(args.model, num_classes=1), size,
             args.batch, args.iterations)
    _row("torchvision resnet50", torchvision.models.resnet50(weights=None), (224, 224), args.batch, args.iterations)


if __name__ == "__main__":
    main()
