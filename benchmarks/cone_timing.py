"""One cone per pixel against 16 rays per pixel: whole `gi-oracle render` commands, and their error.

    python -m gi_oracle.benchmarks.cone_timing [--scenes whitted_1980,reflection] [--size 160x120] [--runs 5]

Per scene, each run a fresh process as a user runs it, with one warm compilation cache
($GI_ORACLE_CACHE of its own, filled by an untimed first run of each command):
- cones: `render SCENE --sampler cone --width W --height H`;
- 16 rays per pixel: `render SCENE --spp 16 --width W --height H` (Whitted's centre ray of each of
  the 4×4 sub-pixels of a pixel, averaged);
- the centre ray: `render SCENE --width W --height H`.
The runs are interleaved; their medians are printed with the ratio cones / 16 rays (at most 1:
the cones are no slower). The error of each image against the box-filtered pixel, the mean of
16×16 sub-pixel centre rays (`--spp 256`), is the mean |difference| over the channels,
on every pixel and on the pixels where the centre ray is off it by more than 1 % (where
anti-aliasing matters; tests/test_cone.py's criterion).
"""

import argparse
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from .grade_timing import gi_oracle_command


def _render(scene, out, width, height, env, *extra):
    command = [*gi_oracle_command(), "render", scene, "--width", str(width), "--height", str(height), "-o", str(out),
               "--no-progress", *extra]
    start = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)}: exit {done.returncode}\n{done.stderr[-2000:]}")
    return time.perf_counter() - start


def _errors(image, truth, aliased):
    err = np.abs(image - truth).mean(-1)
    return float(err.mean()), float(err[aliased].mean()) if aliased.any() else float("nan")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default="whitted_1980,reflection")
    parser.add_argument("--size", default="160x120", help="WxH of the cone image")
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    from gi_oracle.images import read_image

    with tempfile.TemporaryDirectory(prefix="cone-timing-") as tmp:
        root = Path(tmp)
        env = dict(os.environ, GI_ORACLE_CACHE=str(root / "cache"))
        print(f"{width}×{height}, {args.runs} runs each, interleaved, load {os.getloadavg()[0]:.2f}")
        for scene in args.scenes.split(","):
            commands = {"cones": ("--sampler", "cone"), "16 rays": ("--spp", "16"), "centre ray": ()}
            times = {name: [] for name in commands}
            for run in range(args.runs + 1):  # the first fills the cache, untimed
                for name, extra in commands.items():
                    seconds = _render(scene, root / f"{name}.exr", width, height, env, *extra)
                    if run:
                        times[name].append(seconds)
            _render(scene, root / "truth.exr", width, height, env, "--spp", "256")
            truth = read_image(root / "truth.exr").rgb
            images = {name: read_image(root / f"{name}.exr").rgb for name in commands}
            centre_err = np.abs(images["centre ray"] - truth).mean(-1)
            aliased = centre_err > 0.01 * np.maximum(truth.mean(-1), 0.05)
            median = {name: statistics.median(t) for name, t in times.items()}
            print(f"\n{scene} ({aliased.mean():.1%} of the pixels aliased by the centre ray), load "
                  f"{os.getloadavg()[0]:.2f}")
            print(f"  {'':12s} {'median s':>9s} {'range s':>13s} {'error, all':>11s} {'aliased':>9s}")
            for name, t in times.items():
                e_all, e_aliased = _errors(images[name], truth, aliased)
                print(f"  {name:12s} {median[name]:9.2f} {min(t):6.2f}–{max(t):<6.2f} {e_all:11.5f} {e_aliased:9.5f}")
            print(f"  cones / 16 rays: {median['cones'] / median['16 rays']:.2f} of the time")


if __name__ == "__main__":
    main()
