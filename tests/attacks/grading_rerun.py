"""Issue 31's items 8 and 9 again: the scores of a correct render made at 1/2 and 1/4 of its size and scaled back
up (Pillow's box, bilinear, bicubic and Lanczos), of flat colours (one per material), and of correct renders, on
the synthetic scene of tests/builders.py, as tests/test_grading_detail.py grades them.

    python tests/attacks/grading_rerun.py

Run it with an earlier checkout's Python (`OLD/.venv/bin/python tests/attacks/grading_rerun.py`) for its figures.
"""
import os
import sys
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np
from PIL import Image as P
from builders import H, W, mc, synthetic_image, synthetic_material_ids, synthetic_reference
from gi_oracle.benchmarks.grading import GradeOptions, compare

truth = synthetic_image()
ref = synthetic_reference(truth)
opts = GradeOptions(metrics=False)

def resize(a, size, how):
    return np.stack([np.asarray(P.fromarray(np.ascontiguousarray(a[..., c], np.float32), "F").resize(size, how))
                     for c in range(3)], -1)

rows = []
for k in (2, 4):
    for name, how in (("box", P.BOX), ("bilinear", P.BILINEAR), ("bicubic", P.BICUBIC), ("lanczos", P.LANCZOS)):
        img = resize(resize(truth, (W // k, H // k), how), (W, H), how)
        r = compare(img, ref, options=opts)
        rows.append((f"{k}x down-up {name}", r.score, r.diagnoses))
ids = synthetic_material_ids()
flat = np.zeros_like(truth)
for m in np.unique(ids):
    flat[ids == m] = truth[ids == m].mean(axis=0)
r = compare(flat, ref, options=opts)
rows.append(("flat colours (mean per material)", r.score, r.diagnoses))
for s in (16, 64):
    r = compare(mc(truth, s, seed=7), ref, options=opts)
    rows.append((f"correct {s} spp", r.score, r.diagnoses))
for name, score, diag in rows:
    print(f"{name:34s} {score:7.2f}  {','.join(diag) or '-'}")
