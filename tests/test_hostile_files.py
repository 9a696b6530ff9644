"""Hostile and broken files, as a student hands them in or a careless teacher passes them: each is
refused in one line (exit 2 for the teacher's input, a grade of 0 with the reason for a student's
image), never a traceback, never a program run on the file's behalf."""

import argparse
import json
import os
import subprocess
import sys
import zlib
import struct

import numpy as np
import pytest

from gi_oracle.cli import errors, grade as cmd_grade
from gi_oracle.images import ImageError, read_image, write_image

EPS = (b"%!PS-Adobe-3.0 EPSF-3.0\n%%BoundingBox: 0 0 8 6\n%%EndComments\n"
       b"/Helvetica findfont 4 scalefont setfont 0 0 moveto (pwned) show\nshowpage\n%%EOF\n")


def grade_cli(*argv):
    """`gi-oracle grade ARGV` with the exit codes of docs/command_line.md §Exit codes (an internal error is raised)."""
    parser = argparse.ArgumentParser()
    cmd_grade.add_arguments(parser)
    try:
        return cmd_grade.run(parser.parse_args([str(a) for a in argv]))
    except Exception as e:
        code = errors.exit_code(e)
        if code is None:
            raise
        return code


@pytest.fixture
def reference(tmp_path):
    truth = np.full((6, 8, 3), 0.5, np.float32)
    truth[:, :4] = 0.1  # information enough to be a reference
    return write_image(tmp_path / "ref.exr", truth)


# --- Pillow decodes an allowlist of formats, and never runs Ghostscript ------------------------

def test_postscript_named_png_is_refused_and_ghostscript_never_runs(tmp_path):
    """A fake `gs` first on PATH leaves a marker if anything runs it (Pillow's EPS plugin would,
    on the student's PostScript, as the teacher)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    marker = tmp_path / "ghostscript-ran"
    gs = bin_dir / "gs"
    gs.write_text(f"#!/bin/sh\ntouch {marker}\nexit 1\n")
    gs.chmod(0o755)
    (tmp_path / "render.png").write_bytes(EPS)
    code = ("import sys\nfrom gi_oracle.images import read_image, ImageError\n"
            "try:\n    read_image(sys.argv[1], expected_size=(8, 6))\n"
            "except ImageError as e:\n    print('REFUSED', e)\n")
    env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "render.png")], env=env,
                         capture_output=True, text=True, timeout=120)
    assert not marker.exists(), "Ghostscript ran on the submission"
    assert out.stdout.startswith("REFUSED") and "PostScript" in out.stdout, (out.stdout, out.stderr[-2000:])


@pytest.mark.parametrize("fmt", ["GIF", "ICO", "PCX", "PDF"])
def test_formats_outside_the_allowlist_are_refused(tmp_path, fmt):
    """Real files Pillow would open (PDF it only writes), each refused from its first bytes."""
    from PIL import Image as PILImage

    PILImage.fromarray(np.full((6, 8, 3), 100, np.uint8)).save(tmp_path / "render.png", format=fmt)
    with pytest.raises(ImageError, match="not an image format gi-oracle reads"):
        read_image(tmp_path / "render.png")


def test_the_allowed_pillow_formats_still_read(tmp_path):
    from PIL import Image as PILImage

    code = np.zeros((6, 8, 3), np.uint8)
    code[:, :4] = 200
    for name, fmt in (("a.jpg", "JPEG"), ("a.bmp", "BMP"), ("a.tif", "TIFF"), ("a.tga", "TGA")):
        PILImage.fromarray(code).save(tmp_path / name, format=fmt)
        image = read_image(tmp_path / name, expected_size=(8, 6))
        assert image.format == fmt.lower() and abs(image.rgb[0, 0, 0] - 0.578) < 0.02, name


# --- Every submission gets a grade (issue 19, item 3) ------------------------------------------

def test_a_wrong_size_image_is_graded_zero_with_both_sizes(tmp_path, reference):
    write_image(tmp_path / "wrong_size.png", np.full((5, 7, 3), 0.5, np.float32))
    r = tmp_path / "r.json"
    code = grade_cli("--image", tmp_path / "wrong_size.png", "--reference", reference, "--gradescope", r,
                     "--json", tmp_path / "g.json", "--report", tmp_path / "g.html", "--no-metrics")
    assert code == 1
    results = json.loads(r.read_text())
    assert results["score"] == 0 and results["max_score"] == 100
    words = results["output"] + " ".join(t["output"] for t in results["tests"])
    assert "7×5" in words and "8×6" in words
    grade = json.loads((tmp_path / "g.json").read_text())
    assert grade["diagnoses"] == ["wrong_resolution"] and grade["passed"] is False
    assert (grade["metrics"]["width"], grade["metrics"]["height"]) == (7, 5)
    assert (grade["metrics"]["expected_width"], grade["metrics"]["expected_height"]) == (8, 6)
    assert "7×5" in (tmp_path / "g.html").read_text()


@pytest.mark.parametrize("kind", ["missing", "postscript", "truncated", "fifo"])
def test_an_unreadable_image_is_graded_zero_as_unreadable(tmp_path, reference, kind):
    path = tmp_path / "render.png"
    if kind == "postscript":
        path.write_bytes(EPS)
    elif kind == "truncated":
        path.write_bytes(b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR")
    elif kind == "fifo":
        os.mkfifo(path)
    r = tmp_path / "r.json"
    assert grade_cli("--image", path, "--reference", reference, "--gradescope", r, "--json", tmp_path / "g.json",
                     "--no-metrics") == 1
    assert json.loads(r.read_text())["score"] == 0
    grade = json.loads((tmp_path / "g.json").read_text())
    assert grade["diagnoses"] == ["unreadable"] and "render.png" in grade["checks"][0]["output"]


def test_the_teachers_own_bad_input_stays_exit_2(tmp_path, reference):
    write_image(tmp_path / "good.exr", np.full((6, 8, 3), 0.5, np.float32))
    assert grade_cli("--image", tmp_path / "good.exr", "--reference", tmp_path / "absent.exr") == 2
    assert grade_cli("--image", tmp_path / "good.exr", "--scene", tmp_path / "absent.json") == 2


# --- Internal errors become one-line refusals (issue 18, item 10) ------------------------------

def test_a_p3_value_beyond_int64_is_refused(tmp_path):
    (tmp_path / "big.ppm").write_bytes(b"P3\n1 1\n255\n" + b"9" * 30 + b" 0 0\n")
    with pytest.raises(ImageError, match="outside 0..255"):
        read_image(tmp_path / "big.ppm")
    (tmp_path / "neg.ppm").write_bytes(b"P3\n1 1\n255\n-" + b"9" * 30 + b" 0 0\n")
    with pytest.raises(ImageError, match="outside 0..255"):
        read_image(tmp_path / "neg.ppm")


def test_a_truncated_exr_is_called_truncated_not_deep(tmp_path):
    write_image(tmp_path / "full.exr", np.full((6, 8, 3), 0.5, np.float32))
    data = (tmp_path / "full.exr").read_bytes()
    for cut in (12, 40, 100, len(data) // 2, len(data) - 10):
        (tmp_path / "cut.exr").write_bytes(data[:cut])
        with pytest.raises(ImageError) as e:
            read_image(tmp_path / "cut.exr")
        assert "deep" not in str(e.value) and "truncated" in str(e.value), (cut, str(e.value))


# --- Files honest renderers write, read (issue 18, item 13) ------------------------------------

ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))


def png_16bit_interlaced(path, code):
    """An Adam7-interlaced 16-bit RGB PNG of `code` (H, W, 3) uint16, each pass's rows filter 0."""
    h, w, _ = code.shape
    raw = b""
    for x0, y0, dx, dy in ADAM7:
        sub = code[y0::dy, x0::dx]
        if sub.size:
            raw += b"".join(b"\0" + row.astype(">u2").tobytes() for row in sub)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 1))
                     + chunk(b"sRGB", b"\0") + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


@pytest.mark.parametrize("size", [(1, 1), (3, 5), (8, 8), (13, 7)])
def test_a_16_bit_interlaced_png_reads(tmp_path, size):
    w, h = size
    code = np.random.default_rng(w * h).integers(0, 65536, (h, w, 3)).astype(np.uint16)
    png_16bit_interlaced(tmp_path / "i.png", code)
    image = read_image(tmp_path / "i.png", expected_size=size)
    from gi_oracle.images import srgb_decode

    assert image.bits == 16 and np.allclose(image.rgb, srgb_decode(code / 65535.0), atol=1e-6)


def tiled_exr(path, rgb, mode, compression="ZIP_COMPRESSION"):
    """A tiled EXR by OpenEXR's own writer; with MIPMAP_LEVELS it writes the base level only (its
    chunk table lists the other levels at offset 0), which OpenEXR's generic reader then refuses."""
    import OpenEXR

    tiles = OpenEXR.TileDescription()
    tiles.xSize, tiles.ySize = 16, 8
    tiles.mode, tiles.roundingMode = getattr(OpenEXR, mode), OpenEXR.ROUND_DOWN
    channels = {c: np.ascontiguousarray(rgb[..., k]) for k, c in enumerate("RGB")}
    channels["A"] = np.ones(rgb.shape[:2], np.float16)
    header = {"compression": getattr(OpenEXR, compression), "type": OpenEXR.tiledimage, "tiles": tiles}
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))
    return path


@pytest.mark.parametrize("mode,compression", [("ONE_LEVEL", "ZIP_COMPRESSION"), ("MIPMAP_LEVELS", "ZIP_COMPRESSION"),
                                              ("MIPMAP_LEVELS", "RLE_COMPRESSION"), ("RIPMAP_LEVELS", "NO_COMPRESSION"),
                                              ("MIPMAP_LEVELS", "ZIPS_COMPRESSION")])
def test_a_tiled_or_mipmapped_exr_reads_its_base_level(tmp_path, mode, compression):
    rgb = np.random.default_rng(1).random((37, 70, 3)).astype(np.float32)
    rgb[:, :30] = 0.25  # runs, for RLE
    image = read_image(tiled_exr(tmp_path / "t.exr", rgb, mode, compression), expected_size=(70, 37))
    assert np.array_equal(image.rgb, rgb) and image.alpha is not None and image.alpha.min() == 1


def test_a_truncated_mipmapped_exr_is_called_truncated(tmp_path):
    rgb = np.random.default_rng(2).random((37, 70, 3)).astype(np.float32)
    data = tiled_exr(tmp_path / "t.exr", rgb, "MIPMAP_LEVELS").read_bytes()
    (tmp_path / "cut.exr").write_bytes(data[:len(data) - 100])
    with pytest.raises(ImageError, match="truncated"):
        read_image(tmp_path / "cut.exr")
