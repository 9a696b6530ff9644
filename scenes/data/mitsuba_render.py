"""Render a gi-oracle scene exported for Mitsuba 3 (`gi-oracle scenes export SCENE --to mitsuba`)
whose point lights do not fall off with distance (falloff `none`, the Whitted scenes' lights).

Mitsuba's own point light falls off as 1/d²; this file registers `point_nofalloff`, a point light
whose irradiance is I·cos θ at every distance, as docs/methods.md §path has it. Run it beside the
scene:

    python STEM_render.py [-o STEM.exr] [--spp N] [--variant scalar_rgb]

or import it (it registers the plugin) before `mi.load_file("STEM.xml")`. It needs only mitsuba.
"""

import argparse
from pathlib import Path

import mitsuba as mi


def register(variant="scalar_rgb"):
    """Set the variant and register `point_nofalloff` in it."""
    mi.set_variant(variant)
    import drjit as dr

    class PointNoFalloff(mi.Emitter):
        def __init__(self, props):
            mi.Emitter.__init__(self, props)
            self.position = mi.Point3f(props["position"])
            self.intensity = mi.Color3f(props["intensity"])  # (an `rgb` property: linear sRGB)
            self.m_flags = mi.EmitterFlags.DeltaPosition

        def sample_direction(self, it, sample, active=True):
            ds = mi.DirectionSample3f()
            ds.p, ds.n, ds.uv, ds.time = self.position, mi.Normal3f(0.0), mi.Point2f(0.0), it.time
            ds.pdf, ds.delta = 1.0, True
            d = self.position - it.p
            ds.dist = dr.norm(d)
            ds.d = d / ds.dist
            ds.emitter = self
            return ds, mi.Spectrum(self.intensity)  # I, not I/d²

        def pdf_direction(self, it, ds, active=True):
            return 0.0

        def eval_direction(self, it, ds, active=True):
            return mi.Spectrum(self.intensity)

        def eval(self, si, active=True):
            return 0.0

        def traverse(self, callback):
            pass

        def to_string(self):
            return "PointNoFalloff[gi-oracle falloff none]"

    mi.register_emitter("point_nofalloff", lambda props: PointNoFalloff(props))


def main():
    here = Path(__file__)
    scene = here.with_name(here.stem.removesuffix("_render") + ".xml")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", default=str(scene.with_suffix(".exr")))
    parser.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the scene's)")
    parser.add_argument("--variant", default="scalar_rgb")
    args = parser.parse_args()
    register(args.variant)
    image = mi.render(mi.load_file(str(scene)), spp=args.spp or 0)
    mi.Bitmap(image).write(args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
