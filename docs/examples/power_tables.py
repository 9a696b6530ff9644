"""The power of `chi2_test` and `compare_renders`, measured: the tables of docs/renderer_authors.md.

    python docs/examples/power_tables.py [--seeds 5] [--json power.json]

chi2_test: a GGX distribution of normals (pdf D(m)·cos θm, α = 0.3, NumPy), its samples drawn with
α·(1 + δ) against the pdf of α, at n samples, `resolution=(16, 32)` on the hemisphere, α = 0.01;
each cell the share of seeds that rejected, beside chi2_samples_needed's n for 90 % power.
compare_renders: Mitsuba 3's Cornell box (64×64, `scalar_rgb`), a 1024 spp
reference (one per seed) against an image at spp with the light k % brighter; the share of seeds
that rejected, beside smallest_bias_caught (90 % power, the median over the trials) from the
images' own variances.
"""

import argparse
import json
import sys

import numpy as np

from gi_oracle.validators import chi2_test, hemisphere_chart
from gi_oracle.validators.image_tests import compare_renders, smallest_bias_caught
from gi_oracle.validators.statistics import chi2_samples_needed

ALPHA_GGX = 0.3


def ggx_sampler(alpha):
    def sample(u):
        u = u.astype(np.float64)
        tan2 = alpha ** 2 * u[:, 0] / np.maximum(1.0 - u[:, 0], 1e-300)
        cos = 1.0 / np.sqrt(1.0 + tan2)
        sin, phi = np.sqrt(np.maximum(1.0 - cos ** 2, 0.0)), 2 * np.pi * u[:, 1]
        return np.stack([sin * np.cos(phi), sin * np.sin(phi), cos], axis=1)
    return sample


def ggx_pdf(alpha):
    def pdf(m):
        cos = np.clip(m[:, 2], 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            tan2 = (1.0 - cos ** 2) / cos ** 2
            d = alpha ** 2 / (np.pi * cos ** 4 * (alpha ** 2 + tan2) ** 2)
        return np.where(cos > 0, d * cos, 0.0)
    return pdf


def chi2_table(seeds, deltas=(0.01, 0.02, 0.05, 0.10), sizes=(10_000, 50_000, 200_000, 1_000_000)):
    rows = []
    for delta in deltas:
        sample, pdf = ggx_sampler(ALPHA_GGX * (1 + delta)), ggx_pdf(ALPHA_GGX)
        needed, _ = chi2_samples_needed(pdf, ggx_pdf(ALPHA_GGX * (1 + delta)), hemisphere_chart(),
                                        resolution=(16, 32), power=0.9)
        row = {"delta": delta, "needed_for_90_percent": needed, "rejected": {}}
        for n in sizes:
            rejected = sum(not chi2_test(sample, pdf, hemisphere_chart(), n_samples=n, resolution=(16, 32),
                                         seed=seed).passed for seed in range(seeds))
            row["rejected"][n] = rejected / seeds
        rows.append(row)
        print(f"α off by {100 * delta:.0f} %: rejected " + ", ".join(f"{r:.0%} at {n:,}" for n, r in row["rejected"].items())
              + f"; chi2_samples_needed (90 %): {needed:,}", flush=True)
    return rows


def cornell(mi, light_scale):
    box = mi.cornell_box()
    box["sensor"]["film"]["width"] = box["sensor"]["film"]["height"] = 64
    radiance = box["light"]["emitter"]["radiance"]
    radiance["value"] = [light_scale * c for c in radiance["value"]]
    return box


def render_with_variance(mi, scene, spp, seed):
    scene = dict(scene, integrator={"type": "moment", "nested": scene["integrator"]})
    sensor = dict(scene["sensor"], sampler={"type": "independent", "sample_count": spp})
    sensor["film"] = dict(sensor["film"], rfilter={"type": "box"})
    scene["sensor"] = sensor
    channels = np.array(mi.render(mi.load_dict(scene), seed=seed), np.float64)
    m1, m2 = channels[..., 3:6], channels[..., 6:9]  # XYZ: the moments of the nested image
    return m1, np.maximum(m2 - m1 ** 2, 0.0) / (spp - 1)


def render_table(seeds, brighter=(0.01, 0.03, 0.05), spps=(16, 64, 256), reference_spp=1024):
    import mitsuba as mi

    variant = "scalar_rgb"  # llvm_ad_rgb's path tracer stops LLVM on some CPUs ("Cannot select: fminimum")
    mi.set_variant(variant)
    # a reference of its own per seed: one shared reference's noise would bias every trial alike
    references = [render_with_variance(mi, cornell(mi, 1.0), reference_spp, seed=1000 + seed) for seed in range(seeds)]
    rows = []
    for spp in spps:
        caught = []
        row = {"spp": spp, "rejected": {}}
        for k in brighter:
            rejected = 0
            for seed, (reference, var_reference) in enumerate(references):
                image, var_image = render_with_variance(mi, cornell(mi, 1.0 + k), spp, seed)
                rejected += not compare_renders(image, reference, var_image, var_reference, warn=False).passed
                caught.append(float(np.min(smallest_bias_caught(reference, var_image, var_reference))))
            row["rejected"][k] = rejected / seeds
        row["smallest_bias_caught_90_percent"] = float(np.median(caught))
        rows.append(row)
        print(f"{spp} spp against {reference_spp} ({variant}): rejected "
              + ", ".join(f"{r:.0%} at +{100 * k:.0f} %" for k, r in row["rejected"].items())
              + f"; smallest_bias_caught (90 %, median): {100 * row['smallest_bias_caught_90_percent']:.2f} %",
              flush=True)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--json")
    parser.add_argument("--skip", choices=["chi2", "renders"])
    args = parser.parse_args(argv)
    out = {}
    if args.skip != "chi2":
        out["chi2"] = chi2_table(args.seeds)
    if args.skip != "renders":
        out["renders"] = render_table(args.seeds)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
