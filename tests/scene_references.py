"""The stored reference images of the bundled scenes: where they live, how they are made, how
an image is compared with one.

A reference is the oracle's `whitted` render of a bundled scene at SIZE, float32, stored as
`tests/references/<scene>.exr`. Regenerate them after a deliberate change of the oracle with
`pytest tests/test_scene_images.py --regenerate-references` or `python -m tests.regenerate`.
"""

import functools
from pathlib import Path

import numpy as np

SIZE = (64, 48)  # width, height: small enough for CI, the same for every scene (one compile each)
FOLDER = Path(__file__).parent / "references"
RTOL = 1e-3  # relative tolerance of one pixel, max over channels
FLOOR = 1e-3  # ... relative to max(|reference|, FLOOR), so that black pixels need not match to 1e-9


def bundled():
    from gi_oracle.scenes.loader import bundled_scenes

    return sorted(bundled_scenes())


def reference_path(name):
    return FOLDER / f"{name}.exr"


@functools.lru_cache(maxsize=None)
def oracle_render(name, precision="float32"):
    """The oracle's whitted render of a bundled scene at SIZE (cached: tests share it)."""
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene

    img = render(load_scene(name, *SIZE), "whitted", progress=False, precision=precision).rgb
    img.setflags(write=False)
    return img


def relative_error(image, reference, floor=FLOOR):
    """Per-pixel max over channels of |image − reference| / max(|reference|, floor)."""
    image, reference = np.asarray(image, np.float64), np.asarray(reference, np.float64)
    return (np.abs(image - reference) / np.maximum(np.abs(reference), floor)).max(axis=-1)


def fraction_close(image, reference, rtol=RTOL, floor=FLOOR):
    """The fraction of pixels within rtol of the reference (relative_error ≤ rtol)."""
    return float(np.mean(relative_error(image, reference, floor) <= rtol))


def regenerate(names=None):
    from gi_oracle.images import write_image

    FOLDER.mkdir(exist_ok=True)
    written = []
    for name in names or bundled():
        path = reference_path(name)
        write_image(path, oracle_render(name), metadata={"method": "whitted", "spp": 1, "scene": name})
        written.append(path)
    return written
