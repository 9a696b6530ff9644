"""How long a student waits for each re-grade of `gi-oracle grade --watch`: one warm process, the
image rewritten with a different defect each time.

    python -m gi_oracle.benchmarks.watch_timing [--scene cornell_box] [--method path] [--spp 64]

Renders the scene once as the student's image (its reference is rendered or read from the cache
first), starts `gi-oracle grade --watch IMAGE`, then writes the image five times more: flipped,
sRGB-encoded, at half its brightness, mirrored, and right again. Prints each verdict line with the
seconds the watch measured for it (the verdict; what fixing is worth comes after it).
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="cornell_box")
    parser.add_argument("--method", default="path")
    parser.add_argument("--spp", type=int, default=64, help="samples per pixel of the reference")
    args = parser.parse_args(argv)
    import numpy as np

    from gi_oracle.images import read_image, srgb_encode, write_image

    with tempfile.TemporaryDirectory(prefix="watch-timing-") as tmp:
        image = Path(tmp) / "render.exr"
        common = ["--scene", args.scene, "--method", args.method, "--spp", str(args.spp)]
        subprocess.run([sys.executable, "-m", "gi_oracle", "render", args.scene, "--method", args.method,
                        "--spp", str(args.spp), "--seed", "7", "-o", str(image), "--no-progress"], check=True,
                       capture_output=True)
        good = read_image(image).rgb
        proc = subprocess.Popen([sys.executable, "-m", "gi_oracle", "grade", "--watch", str(image), *common],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
        verdicts, lines = [], []
        reader = threading.Thread(target=lambda: [lines.append(line.rstrip()) for line in proc.stdout], daemon=True)
        reader.start()
        try:
            for img in (None, good[::-1], srgb_encode(np.clip(good, 0, 1)), good * 0.5, good[:, ::-1], good):
                if img is not None:
                    write_image(image, np.ascontiguousarray(img, np.float32))
                deadline, wanted = time.monotonic() + 600, len(verdicts) + 1
                while len(verdicts) < wanted and time.monotonic() < deadline:
                    verdicts = [v for v in lines if v.startswith(("PASSED", "FAILED"))]
                    time.sleep(0.05)
                time.sleep(1.0)  # (its score_if_fixed, then a quiet file again)
        finally:
            os.killpg(proc.pid, 2)
            proc.wait(timeout=60)
    print(f"gi-oracle grade --watch, {args.scene} by {args.method} ({args.spp} spp reference):")
    for n, v in enumerate(verdicts):
        print(f"  {n + 1}. {v}")
    seconds = [float(m.group(1)) for v in verdicts[1:] if (m := re.search(r"\(([0-9.]+) s\)", v))]
    if seconds:
        print(f"  re-grades 2-{len(verdicts)}: {min(seconds):.2f}-{max(seconds):.2f} s")


if __name__ == "__main__":
    main()
