"""Throughput of the path tracer: samples per second on the Cornell box at 256×256, and the compile time.

    python -m gi_oracle.benchmarks.path_bench [--spp 4] [--size 256] [--lanes 1024] [--scene cornell_box]

A script, not a test. Compile time is that of one single-device program (reference.estimator:
every device runs it on LANES pixels per call); samples/s counts camera samples (paths), after
compilation, over all local devices.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="cornell_box")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--lanes", type=int, default=None)
    args = parser.parse_args(argv)

    from gi_oracle.reference import estimator, path
    from gi_oracle.reference.scene import astype
    from gi_oracle.scenes import load_scene

    lanes = args.lanes or estimator.LANES
    loaded = load_scene(args.scene, args.size, args.size)
    scene = astype(loaded.scene, jnp.float32)
    integ = path.integrator(path.PathOptions(True, estimator.scene_traits(scene)))
    fn = estimator.device_estimator(integ)
    scalars = (jnp.uint32(0), jnp.int32(0), jnp.int32(args.spp), jnp.int32(1), jnp.bool_(False),
               jnp.int32(args.size), jnp.int32(args.size), ())
    t0 = time.perf_counter()
    fn.lower(scene, jnp.zeros(lanes, jnp.int32), *scalars).compile()
    compile_s = time.perf_counter() - t0

    # the render itself (first the device's compile cache is filled by the same call shape)
    estimator.estimate(integ, scene, np.arange(lanes), seed=0, first=0, count=1, width=args.size,
                      height=args.size, params=(), lanes=lanes, progress=False)
    t0 = time.perf_counter()
    result = path.render_path(loaded, scene, spp=args.spp, seed=1, lanes=lanes, progress=False)
    render_s = time.perf_counter() - t0
    samples = args.size * args.size * args.spp
    devices = jax.local_devices()
    print(f"scene {args.scene} {args.size}×{args.size}, {args.spp} spp, {lanes} lanes/device, "
          f"{len(devices)} × {devices[0].device_kind}")
    print(f"compile time      {compile_s:8.2f} s")
    print(f"render time       {render_s:8.2f} s")
    print(f"samples/s         {samples / render_s:10.0f}")
    print(f"mean radiance     {np.round(result.rgb.mean(axis=(0, 1)), 4)}")


if __name__ == "__main__":
    main()
