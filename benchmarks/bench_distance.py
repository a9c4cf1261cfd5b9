"""Benchmark the distance pipeline on this CPU: fused YOLOv7 / YOLOv7-tiny with the distance
output, forward alone and end to end (forward, decode, NMS carrying the distances).

Prints images/s at 640 x 640 (the thesis' input) and at the chapter's 128 x 416 for each model
with ``distance=True`` (1 class, class-agnostic distance, deploy form after ``fuse()``), and
how long ``metrics.distance_report`` and the pinhole baseline take per image. Batch 1,
``torch.inference_mode``, two warm-up passes. The figures depend on the machine and its load:
compare rows of one run only. (``benchmarks/bench_yolov7.py`` gives the plain detectors.)

    .venv/bin/python -m benchmarks.bench_distance [--models yolov7 yolov7-tiny] [--iterations 5] [--threads 2]
"""
import argparse
import time

import torch

from thesislib import models
from thesislib.metrics import distance_report
from thesislib.metrics.detection import images_per_second
from thesislib.tasks import distance as task


def _end_to_end(model: torch.nn.Module, size: tuple[int, int], iterations: int) -> float:
    x = torch.rand(1, 3, *size)
    for _ in range(2):
        task.predict(model, x, conf_threshold=0.001)
    start = time.perf_counter()
    for _ in range(iterations):
        task.predict(model, x, conf_threshold=0.001)
    return iterations / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["yolov7", "yolov7-tiny"])
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"batch 1, {args.threads} threads, fused, distance=True (1 class); end to end = forward + decode + NMS")
    for name in args.models:
        model = models.create(name, num_classes=1, distance=True).eval().fuse()
        for size in ((640, 640), (128, 416)):
            fps = images_per_second(model, size, 1, args.iterations, fuse=False)
            e2e = _end_to_end(model, size, args.iterations)
            print(f"  {name:<12} {size[0]:>4} x {size[1]:<4} forward {fps:7.2f} img/s   end to end {e2e:7.2f} img/s")
    # Scoring cost: 100 images of 10 vehicles and 30 detections each.
    gen = torch.Generator().manual_seed(0)
    xy = torch.rand(100, 10, 2, generator=gen) * 300
    gt = [dict(boxes=torch.cat([p, p + 40], 1), labels=torch.zeros(10, dtype=torch.long),
               distances=torch.rand(10, generator=gen) * 60 + 1) for p in xy]
    preds = [dict(boxes=torch.cat([g["boxes"], g["boxes"][:, :2].repeat(1, 2).add(torch.tensor([5, 5, 50, 50])),
                                   g["boxes"] + 100]), scores=torch.rand(30, generator=gen),
                  labels=torch.zeros(30, dtype=torch.long), distances=torch.rand(30, generator=gen) * 60)
             for g in gt]
    camera = torch.tensor([240.0, 240.0, 200.0, 60.0])
    start = time.perf_counter()
    for p in preds:
        task.pinhole_distance(p["boxes"], camera, "ground")
    pinhole = (time.perf_counter() - start) / len(preds)
    start = time.perf_counter()
    distance_report(preds, gt)
    report = (time.perf_counter() - start) / len(preds)
    print(f"  pinhole baseline {pinhole * 1e6:7.1f} us/image   distance_report {report * 1e3:6.2f} ms/image "
          "(10 vehicles, 30 detections)")


if __name__ == "__main__":
    main()
