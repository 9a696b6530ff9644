"""gi_oracle.images: every format round-trips, reads what other writers write, and fails in words."""

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from builders import hostile_images, png_claiming
from gi_oracle.images import ImageError
from gi_oracle.images import quantise_srgb, read_image, read_image_header, srgb_decode, srgb_encode, write_image


@pytest.fixture
def rgb():
    """A small HDR test picture: a gradient with values above 1 and a dark corner (not square, so
    that a transpose shows)."""
    rng = np.random.default_rng(7)
    h, w = 11, 17
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([x / (w - 1), y / (h - 1), 0.25 + 0 * x], axis=-1) * 1.5
    img += rng.uniform(0, 0.05, img.shape)
    img[:3, :3] = 1e-3
    return img.astype(np.float32)


# --- sRGB ---------------------------------------------------------------------------------------

def test_srgb_known_values():
    assert srgb_encode(0.5) == pytest.approx(0.735357, abs=1e-5)
    assert srgb_encode(0.18) == pytest.approx(0.461356, abs=1e-5)
    assert srgb_decode(0.5) == pytest.approx(0.214041, abs=1e-5)
    assert srgb_encode(0.0) == 0.0 and srgb_encode(1.0) == pytest.approx(1.0)
    # The knee: 12.92·0.0031308 = 0.04045, and both pieces meet there.
    assert srgb_encode(0.0031308) == pytest.approx(0.04045, abs=1e-5)
    assert srgb_decode(0.04045) == pytest.approx(0.0031308, abs=1e-7)
    assert srgb_encode(2.0) == 1.0 and srgb_encode(-1.0) == 0.0  # clipped
    assert int(quantise_srgb(0.5)) == 188  # round(0.735357·255)


def test_srgb_decode_inverts_encode():
    x = np.linspace(0, 1, 10001)
    np.testing.assert_allclose(srgb_decode(srgb_encode(x)), x, atol=1e-12)


# --- Round trips --------------------------------------------------------------------------------

def test_exr_round_trip_with_variance(tmp_path, rgb):
    var = rgb ** 2 * 0.01
    write_image(tmp_path / "a.exr", rgb, variance=var, metadata={"spp": 256, "method": "path"})
    im = read_image(tmp_path / "a.exr")
    assert im.metadata == {"spp": 256, "method": "path"}
    np.testing.assert_array_equal(im.rgb, rgb)
    np.testing.assert_array_equal(im.variance, var)
    assert (im.format, im.encoding, im.bits, im.dtype, im.has_alpha) == ("exr", "linear", 32, "float32", False)
    assert set(im.channels) == {"R", "G", "B", "variance.R", "variance.G", "variance.B"}
    assert im.rgb.dtype == np.float32


def test_pfm_round_trip(tmp_path, rgb):
    write_image(tmp_path / "a.pfm", rgb)
    im = read_image(tmp_path / "a.pfm")
    np.testing.assert_array_equal(im.rgb, rgb)
    assert (im.format, im.encoding, im.bits) == ("pfm", "linear", 32)


@pytest.mark.parametrize("ext,bits", [(".png", 8), (".png", 16), (".ppm", 8), (".ppm", 16)])
def test_display_formats_round_trip_within_quantisation(tmp_path, rgb, ext, bits):
    write_image(tmp_path / f"a{ext}", rgb, bits=bits)
    im = read_image(tmp_path / f"a{ext}")
    assert (im.encoding, im.bits) == ("srgb", bits)
    # Clipped to [0, 1], then within half a code value after sRGB encoding.
    step = 1.0 / ((1 << bits) - 1)
    err = np.abs(srgb_encode(im.rgb) - srgb_encode(np.clip(rgb, 0, 1)))
    assert err.max() <= 0.5 * step + 1e-6
    assert im.quantisation_step == pytest.approx(step)


def test_hdr_round_trip(tmp_path, rgb):
    write_image(tmp_path / "a.hdr", rgb)
    im = read_image(tmp_path / "a.hdr")
    # RGBE keeps 8 bits of mantissa of the largest channel: error ≤ 2^-8 of it.
    tol = rgb.max(axis=-1, keepdims=True) / 256
    assert np.all(np.abs(im.rgb - rgb) <= tol)
    assert (im.format, im.encoding) == ("hdr", "linear")


def test_hdr_run_length_encoding_with_long_runs(tmp_path):
    img = np.zeros((4, 300, 3), np.float32)
    img[:, 100:250] = [0.5, 0.25, 2.0]
    img[1, ::7] = 1.0
    write_image(tmp_path / "runs.hdr", img)
    data = (tmp_path / "runs.hdr").read_bytes()
    assert len(data) < img.size  # the runs were compressed
    im = read_image(tmp_path / "runs.hdr")
    assert np.all(np.abs(im.rgb - img) <= img.max(axis=-1, keepdims=True) / 256)


def test_writing_nan_or_inf_is_refused(tmp_path, rgb):
    for bad in (np.nan, np.inf, -np.inf):
        img = rgb.copy()
        img[2, 3, 1] = bad
        for ext in (".exr", ".pfm", ".png"):
            with pytest.raises(ValueError):
                write_image(tmp_path / f"bad{ext}", img)
    with pytest.raises(ValueError):
        write_image(tmp_path / "bad.exr", rgb, variance=np.full_like(rgb, np.nan))


# --- PFM details --------------------------------------------------------------------------------

def test_pfm_rows_are_stored_bottom_to_top(tmp_path):
    img = np.zeros((2, 3, 3), np.float32)
    img[0] = 1.0  # top row bright
    write_image(tmp_path / "rows.pfm", img)
    data = (tmp_path / "rows.pfm").read_bytes()
    header = b"PF\n3 2\n-1.0\n"
    assert data.startswith(header)
    first_stored_row = np.frombuffer(data[len(header):len(header) + 36], "<f4")
    assert np.all(first_stored_row == 0.0)  # the bottom row comes first


def test_pfm_big_endian_and_grey(tmp_path):
    a = np.arange(6, dtype=np.float32).reshape(2, 3)  # rows top to bottom
    (tmp_path / "be.pfm").write_bytes(b"Pf\n3 2\n1.0\n" + a[::-1].astype(">f4").tobytes())
    im = read_image(tmp_path / "be.pfm")
    np.testing.assert_array_equal(im.rgb[..., 0], a)
    np.testing.assert_array_equal(im.rgb[..., 2], a)
    assert im.channels == ("Y",)
    colour = np.arange(18, dtype=np.float32).reshape(2, 3, 3)
    (tmp_path / "le.pfm").write_bytes(b"PF 3 2 -0.5\n" + colour[::-1].astype("<f4").tobytes())
    np.testing.assert_array_equal(read_image(tmp_path / "le.pfm").rgb, colour)


# --- EXR layouts other renderers write ----------------------------------------------------------

def _exr(path, channels):
    import OpenEXR

    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, channels) as f:
        f.write(str(path))


def test_exr_rgba_half(tmp_path, rgb):
    half = rgb.astype(np.float16)
    _exr(tmp_path / "h.exr", {c: np.ascontiguousarray(half[..., k]) for k, c in enumerate("RGB")}
         | {"A": np.ones(rgb.shape[:2], np.float16)})
    im = read_image(tmp_path / "h.exr")
    np.testing.assert_array_equal(im.rgb, half.astype(np.float32))
    assert (im.bits, im.dtype, im.has_alpha) == (16, "float16", True)
    assert im.variance is None


def test_exr_luminance_only_is_grey(tmp_path, rgb):
    _exr(tmp_path / "y.exr", {"Y": rgb[..., 0].copy()})
    im = read_image(tmp_path / "y.exr")
    for k in range(3):
        np.testing.assert_array_equal(im.rgb[..., k], rgb[..., 0])
    _exr(tmp_path / "z.exr", {"intensity": rgb[..., 1].copy()})
    np.testing.assert_array_equal(read_image(tmp_path / "z.exr").rgb[..., 2], rgb[..., 1])


def test_exr_layers_with_prefixes(tmp_path, rgb):
    channels = {f"ViewLayer.Combined.{c}": np.ascontiguousarray(rgb[..., k]) for k, c in enumerate("RGB")}
    channels |= {f"ViewLayer.Depth.{c}": np.zeros(rgb.shape[:2], np.float32) for c in "RGB"}
    channels |= {f"var.{c}": np.full(rgb.shape[:2], 0.5, np.float32) for c in "RGB"}
    _exr(tmp_path / "layers.exr", channels)
    im = read_image(tmp_path / "layers.exr")
    np.testing.assert_array_equal(im.rgb, rgb)
    np.testing.assert_array_equal(im.variance, 0.5)


def test_exr_interleaved_rgb_channel(tmp_path, rgb):
    _exr(tmp_path / "i.exr", {"RGB": rgb})  # the python API's packed form: written as R, G, B
    np.testing.assert_array_equal(read_image(tmp_path / "i.exr").rgb, rgb)


# --- PNG and PPM from other writers -------------------------------------------------------------

def _png_bytes(array, colour_type, depth, filters):
    """An independent little PNG encoder with chosen per-row filters (PNG spec §9)."""
    h, w = array.shape[:2]
    rows = np.ascontiguousarray(array.astype(">u2" if depth == 16 else np.uint8)).reshape(h, -1).view(np.uint8)
    bpp = rows.shape[1] // w
    raw, prev = bytearray(), [0] * rows.shape[1]
    for j in range(h):
        line, kind = [int(v) for v in rows[j]], filters[j % len(filters)]
        out = []
        for k, x in enumerate(line):
            a = line[k - bpp] if k >= bpp else 0
            b, c = prev[k], (prev[k - bpp] if k >= bpp else 0)
            if kind == 4:
                p = a + b - c
                pred = a if abs(p - a) <= abs(p - b) and abs(p - a) <= abs(p - c) else b if abs(p - b) <= abs(p - c) else c
            else:
                pred = [0, a, b, (a + b) // 2][kind]
            out.append((x - pred) & 255)
        raw += bytes([kind] + out)
        prev = line

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour_type, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(bytes(raw))) + chunk(b"IEND", b""))


def test_png_16_bit_rgba_with_every_filter(tmp_path):
    rng = np.random.default_rng(1)
    code = rng.integers(0, 65536, (6, 5, 4))
    (tmp_path / "f.png").write_bytes(_png_bytes(code, 6, 16, filters=[0, 1, 2, 3, 4]))
    im = read_image(tmp_path / "f.png")
    assert (im.bits, im.has_alpha) == (16, True)
    np.testing.assert_allclose(im.rgb, srgb_decode(code[..., :3] / 65535.0), atol=1e-6)
    np.testing.assert_allclose(im.alpha, code[..., 3] / 65535.0, atol=1e-6)


def test_png_16_bit_grey(tmp_path):
    code = np.arange(12).reshape(3, 4) * 5000
    (tmp_path / "g.png").write_bytes(_png_bytes(code, 0, 16, filters=[4, 1]))
    im = read_image(tmp_path / "g.png")
    np.testing.assert_allclose(im.rgb[..., 1], srgb_decode(code / 65535.0), atol=1e-6)


def test_png_8_bit_grey_rgba_and_palette(tmp_path):
    from PIL import Image as PILImage

    code = np.arange(24, dtype=np.uint8).reshape(4, 6) * 10
    PILImage.fromarray(code, "L").save(tmp_path / "l.png")
    im = read_image(tmp_path / "l.png")
    np.testing.assert_allclose(im.rgb[..., 0], srgb_decode(code / 255.0), atol=1e-6)
    assert im.bits == 8 and not im.has_alpha

    rgba = np.dstack([np.full((4, 6, 3), 128, np.uint8), np.full((4, 6), 200, np.uint8)])
    PILImage.fromarray(rgba, "RGBA").save(tmp_path / "rgba.png")
    im = read_image(tmp_path / "rgba.png")
    assert im.has_alpha and np.allclose(im.rgb, srgb_decode(128 / 255))

    pal = PILImage.fromarray(np.full((4, 6, 3), [255, 0, 64], np.uint8), "RGB").convert("P", palette=PILImage.ADAPTIVE)
    pal.save(tmp_path / "p.png")
    np.testing.assert_allclose(read_image(tmp_path / "p.png").rgb[0, 0], srgb_decode(np.array([255, 0, 64]) / 255), atol=1e-6)


def test_ppm_ascii_with_comments(tmp_path):
    text = b"P3\n# made by a student\n3 2\n# maxval next\n255\n255 0 0  0 255 0  0 0 255\n0 0 0 128 128 128 255 255 255\n"
    (tmp_path / "a.ppm").write_bytes(text)
    im = read_image(tmp_path / "a.ppm")
    assert im.rgb.shape == (2, 3, 3) and im.bits == 8
    np.testing.assert_allclose(im.rgb[0, 0], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(im.rgb[1, 1], srgb_decode(128 / 255), atol=1e-6)


def test_ppm_maxval_not_255(tmp_path):
    (tmp_path / "m.ppm").write_bytes(b"P6 2 1 15\n" + bytes([15, 0, 15, 0, 0, 0]))
    np.testing.assert_allclose(read_image(tmp_path / "m.ppm").rgb[0, 0], [1, 0, 1], atol=1e-6)


# --- Radiance HDR from other writers ------------------------------------------------------------

def _rgbe(value):
    m, e = np.frexp(value)
    return bytes([int(value * 256 / 2.0 ** e)] * 3 + [e + 128])


def test_hdr_flat_and_orientations(tmp_path):
    # A 2×3 picture whose pixel (row j, column i) has value 2^-(3j + i) (exact in RGBE).
    top_down = [[2.0 ** -(3 * j + i) for i in range(3)] for j in range(2)]
    expect = np.array(top_down)

    def write(name, resolution, order):
        body = b"".join(_rgbe(v) for v in order)
        (tmp_path / name).write_bytes(b"#?RGBE\nEXPOSURE=1.0\n\n" + resolution + b"\n" + body)
        return read_image(tmp_path / name).rgb[..., 0]

    flat = [v for row in top_down for v in row]
    rel = 1 / 256  # half a mantissa step, from Radiance's +0.5 reconstruction
    np.testing.assert_allclose(write("a.hdr", b"-Y 2 +X 3", flat), expect, rtol=rel)
    bottom_up = [v for row in top_down[::-1] for v in row]
    np.testing.assert_allclose(write("b.hdr", b"+Y 2 +X 3", bottom_up), expect, rtol=rel)
    mirrored = [v for row in top_down for v in row[::-1]]
    np.testing.assert_allclose(write("c.hdr", b"-Y 2 -X 3", mirrored), expect, rtol=rel)
    columns = [top_down[j][i] for i in range(3) for j in range(2)]
    np.testing.assert_allclose(write("d.pic", b"+X 3 -Y 2", columns), expect, rtol=rel)


def test_hdr_exposure_is_divided_out(tmp_path):
    (tmp_path / "e.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=2\n\n-Y 1 +X 1\n" + _rgbe(1.0))
    assert read_image(tmp_path / "e.hdr").rgb[0, 0, 0] == pytest.approx(0.5, rel=1 / 256)


# --- Bad files ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name,content,words", [
    ("empty.exr", b"", "empty"),
    ("junk.png", b"this is not an image at all", "not an image"),
    ("short.pfm", b"PF\n4 4\n-1.0\n" + b"\0" * 20, "too short"),
    ("header.pfm", b"PF\nfour 4\n-1.0\n" + b"\0" * 200, "header"),
    ("short.ppm", b"P6\n4 4\n255\n" + b"\0" * 10, "too short"),
    ("values.ppm", b"P3\n1 1\n255\n0 0 300\n", "outside"),
    ("bits.pbm", b"P1\n1 1\n1\n", "bitmap"),
    ("cut.hdr", b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 4 +X 4\n" + b"\1" * 10, "truncated"),
    ("res.hdr", b"#?RADIANCE\n\n-Y 4 -Y 4\n" + b"\1" * 64, "resolution"),
    ("trunc.exr", b"\x76\x2f\x31\x01" + b"\0" * 40, "EXR"),
    ("trunc.png", b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR\0\0", ""),
])
def test_bad_files_raise_usage_error_naming_the_file(tmp_path, name, content, words):
    (tmp_path / name).write_bytes(content)
    with pytest.raises(ImageError) as e:
        read_image(tmp_path / name)
    assert name in str(e.value) and words in str(e.value)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(ImageError, match="no such file"):
        read_image(tmp_path / "absent.exr")
    with pytest.raises(ImageError, match="folder"):
        read_image(tmp_path)


def test_format_found_from_content_not_extension(tmp_path, rgb):
    write_image(tmp_path / "a.pfm", rgb)
    (tmp_path / "a.pfm").rename(tmp_path / "misnamed.exr")
    np.testing.assert_array_equal(read_image(tmp_path / "misnamed.exr").rgb, rgb)


# --- Hostile files: refused from the header, without blocking or allocating -----------------------

@pytest.fixture
def hostile(tmp_path):
    import signal

    def never_block(signum, frame):
        raise AssertionError("read_image blocked")

    previous = signal.signal(signal.SIGALRM, never_block)
    signal.alarm(30)  # a FIFO opened without O_NONBLOCK would hang here forever
    yield hostile_images(tmp_path)
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("expected", [None, (5, 4)])
def test_hostile_files_are_refused_by_name(hostile, expected):
    words = {"big.png": "13000×13000", "big16.png": "8000×8000", "big.exr": "50000×50000",
             "window.exr": "bytes to decode", "fifo.exr": "FIFO", "zero.pfm": "device",
             "big.ppm": "100000×10000", "folder.png": "folder"}
    for name, path in hostile.items():
        with pytest.raises(ImageError) as e:
            read_image(path, expected_size=expected)
        assert str(e.value).startswith(str(path)) and words[name] in str(e.value), (name, str(e.value))
        assert "\n" not in str(e.value)


def test_size_other_than_the_scenes_is_refused_before_decoding(tmp_path, rgb):
    h, w = rgb.shape[:2]
    for ext in ("exr", "pfm", "png", "ppm", "hdr"):
        write_image(tmp_path / f"a.{ext}", rgb)
        assert read_image(tmp_path / f"a.{ext}", expected_size=(w, h)).rgb.shape == rgb.shape
        with pytest.raises(ImageError, match=f"{w}×{h} pixels, the scene asks for {w + 1}×{h}"):
            read_image(tmp_path / f"a.{ext}", expected_size=(w + 1, h))
        with pytest.raises(ImageError, match="swapped"):
            read_image(tmp_path / f"a.{ext}", expected_size=(h, w))
        with pytest.raises(ImageError, match="more than the 10 pixels"):
            read_image(tmp_path / f"a.{ext}", max_pixels=10)
    from PIL import Image as PILImage

    PILImage.fromarray(quantise_srgb(rgb)).save(tmp_path / "a.bmp")  # read by Pillow: checked once open
    with pytest.raises(ImageError, match="the scene asks for"):
        read_image(tmp_path / "a.bmp", expected_size=(w + 1, h))
    assert read_image(tmp_path / "a.bmp", expected_size=(w, h)).shape == rgb.shape
    assert read_image_header(tmp_path / "a.png").size == (w, h)


def test_a_file_larger_than_its_header_needs_is_refused(tmp_path):
    (tmp_path / "padded.ppm").write_bytes(b"P6\n2 2\n255\n" + b"\0" * 12 + b"\0" * (17 << 20))
    with pytest.raises(ImageError, match="more than an image of its header's size can need"):
        read_image(tmp_path / "padded.ppm")


def test_zlib_bomb_in_a_16_bit_png_is_cut_at_the_image_size(tmp_path):
    """A 2 × 2 16-bit PNG whose zlib stream inflates to 64 MiB: only the 18 bytes of the image are inflated."""
    import tracemalloc

    path = png_claiming(tmp_path / "bomb.png", 2, 2, depth=16, colour_type=0, zeros=64 << 20)
    tracemalloc.start()
    try:
        image = read_image(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert image.shape == (2, 2, 3) and np.all(image.rgb == 0)
    assert peak < 4 << 20  # bytes: the file (64 KiB) and the image, no 64 MiB buffer


def test_hostile_files_cost_no_memory_in_a_fresh_process(tmp_path):
    """Peak resident memory of a process that meets every hostile file: that of importing NumPy."""
    import json
    import subprocess
    import sys

    script = ("import json, resource, sys; sys.path.insert(0, sys.argv[1]); from pathlib import Path\n"
              "from builders import hostile_images\nfrom gi_oracle.images import ImageError, read_image\n"
              "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\nrefused = 0\n"
              "for path in hostile_images(Path(sys.argv[2])).values():\n"
              "    try:\n        read_image(path)\n    except ImageError:\n        refused += 1\n"
              "print(json.dumps([refused, base, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss]))\n")
    here = str(Path(__file__).parent)
    out = subprocess.run([sys.executable, "-c", script, here, str(tmp_path)], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    refused, base, peak = json.loads(out)
    assert refused == 8
    assert peak - base < 64 << 10  # KiB: the 13000² PNG alone would be 169 MB, the 50000² EXR 30 GB
