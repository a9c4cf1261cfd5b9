"""Benchmark SynthRoad on one core: frames per second of ``frame(i)`` and of ``sequence``.

The bar (DESIGN.md, "Data", item 1; SynthRoad issue) is >= 30 frames/s at 128 x 416 with all
ground truth on ONE core, so numpy/BLAS/OpenCV are pinned to one thread before import.

    .venv/bin/python -m benchmarks.bench_synthroad [--frames 200] [--size 128 416]
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # must precede the numpy import to take effect

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402

from thesislib.data.synthetic import SynthRoad  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--size", type=int, nargs=2, default=(128, 416), metavar=("H", "W"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    road = SynthRoad(seed=args.seed, size=tuple(args.size))
    road.frame(0)  # warm-up: imports, caches
    t0 = time.perf_counter()
    vehicles = sum(len(road.frame(i)) for i in range(args.frames))
    t_frames = time.perf_counter() - t0
    t0 = time.perf_counter()
    seq = road.sequence(args.frames)
    t_seq = time.perf_counter() - t0
    print(f"SynthRoad {args.size[0]}x{args.size[1]}, one thread, {args.frames} frames each")
    print(f"  frame(i):   {args.frames / t_frames:6.1f} frames/s  ({vehicles / args.frames:.1f} vehicles/frame)")
    print(f"  sequence(): {args.frames / t_seq:6.1f} frames/s  ({sum(map(len, seq)) / args.frames:.1f} vehicles/frame)")


if __name__ == "__main__":
    main()
