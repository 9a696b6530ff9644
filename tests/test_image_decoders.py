"""gi_oracle.images decodes every layout the formats allow to the values the file holds: PNG of every
colour type and bit depth, interlaced or not (files made here by NumPy, after the PNG spec), EXR
scanline and tiled, half and float (made by OpenEXR's writer), PFM in both byte orders (NumPy)."""

import struct
import zlib

import numpy as np
import pytest

from gi_oracle.images import read_image, srgb_decode

# Adam7's passes (PNG spec §8.2): first column, first row, column step, row step
ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))
CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # by colour type: grey, RGB, palette, grey+alpha, RGBA
DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}  # PNG spec table 11.1


def _pack(samples, depth):
    """(rows, n) sample values → each row's bytes, big-endian, samples below 8 bits packed MSB first."""
    if depth == 16:
        return samples.astype(">u2").view(np.uint8)
    if depth == 8:
        return samples.astype(np.uint8)
    bits = np.unpackbits(samples.astype(np.uint8)[..., None], axis=-1)[..., 8 - depth:]
    return np.packbits(bits.reshape(samples.shape[0], -1), axis=1)  # a row's last byte padded with zeros


def _filter(rows, bpp, filters):
    """PNG spec §9.2: each row minus its predictor (None, Sub, Up, Average, Paeth) from the unfiltered
    bytes a (left), b (above) and c (above left), with the row's filter type in front."""
    x = rows.astype(np.int64)
    a = np.pad(x, ((0, 0), (bpp, 0)))[:, :-bpp]
    b = np.pad(x, ((1, 0), (0, 0)))[:-1]
    c = np.pad(b, ((0, 0), (bpp, 0)))[:, :-bpp]
    p = a + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
    kinds = np.resize(np.asarray(filters), len(rows))[:, None]
    pred = np.choose(kinds, [np.zeros_like(x), a, b, (a + b) // 2, paeth])
    return np.concatenate([kinds, (x - pred) & 255], axis=1).astype(np.uint8)


def _chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_bytes(code, colour_type, depth, *, interlace=False, filters=(0, 1, 2, 3, 4), palette=None, alphas=None):
    """A PNG of `code` (H, W, channels) sample values: each pass (one, or Adam7's seven) packed and
    filtered on its own, the scanlines in one zlib stream; PLTE (and tRNS) for a palette."""
    h, w = code.shape[:2]
    code = code.reshape(h, w, -1)
    bpp = max(1, code.shape[2] * depth // 8)
    raw = b""
    for x0, y0, dx, dy in ADAM7 if interlace else ((0, 0, 1, 1),):
        sub = code[y0::dy, x0::dx]
        if sub.size:  # a pass with no pixels has no scanlines
            raw += _filter(_pack(sub.reshape(sub.shape[0], -1), depth), bpp, filters).tobytes()
    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour_type, 0, 0, int(interlace))
    extra = b""
    if palette is not None:
        extra += _chunk(b"PLTE", np.asarray(palette, np.uint8).tobytes())
    if alphas is not None:
        extra += _chunk(b"tRNS", np.asarray(alphas, np.uint8).tobytes())
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + extra + _chunk(b"IDAT", zlib.compress(raw))
            + _chunk(b"IEND", b""))


PNG_CASES = [(t, d, i, size) for t, depths in DEPTHS.items() for d in depths for i in (False, True)
             for size in ((13, 7), (1, 1), (3, 2))]


@pytest.mark.parametrize("colour_type,depth,interlace,size", PNG_CASES)
def test_png_reads_the_sample_values_of_every_colour_type_and_depth(tmp_path, colour_type, depth, interlace, size):
    """Linear value = sRGB decode of sample / (2^depth − 1) (PNG spec §13.12, IEC 61966-2-1);
    a palette's entries are 8 bit."""
    w, h = size
    rng = np.random.default_rng([colour_type, depth, interlace, w])
    c = CHANNELS[colour_type]
    code = rng.integers(0, 1 << depth, (h, w, c))
    palette = rng.integers(0, 256, (1 << depth, 3)) if colour_type == 3 else None
    (tmp_path / "a.png").write_bytes(png_bytes(code, colour_type, depth, interlace=interlace, palette=palette))
    image = read_image(tmp_path / "a.png", expected_size=size)

    colour = palette[code[..., 0]] / 255 if palette is not None else code[..., :3 if c >= 3 else 1] / (2 ** depth - 1)
    expect = np.broadcast_to(srgb_decode(colour), (h, w, 3)).astype(np.float32)
    np.testing.assert_array_equal(image.rgb, expect)
    assert (image.bits, image.encoding, image.format) == (16 if depth == 16 else 8, "srgb", "png")
    if c in (2, 4):
        np.testing.assert_array_equal(image.alpha, (code[..., -1] / (2 ** depth - 1)).astype(np.float32))
    else:
        assert image.alpha is None and not image.has_alpha


def test_png_palette_with_transparency_reads_its_alpha(tmp_path):
    index = np.array([[0, 1, 2], [2, 1, 0]])
    palette, alphas = [[255, 0, 0], [0, 255, 0], [0, 0, 255]], [0, 128]  # the third entry opaque
    (tmp_path / "p.png").write_bytes(png_bytes(index, 3, 8, palette=palette, alphas=alphas))
    image = read_image(tmp_path / "p.png")
    np.testing.assert_array_equal(image.rgb, srgb_decode(np.array(palette)[index] / 255).astype(np.float32))
    np.testing.assert_array_equal(image.alpha, (np.array([0, 128, 255])[index] / 255).astype(np.float32))


def test_png_gamma_one_without_srgb_is_linear(tmp_path):
    code = np.arange(12).reshape(3, 4) * 5000
    data = png_bytes(code, 0, 16)
    gama = _chunk(b"gAMA", struct.pack(">I", 100000))
    (tmp_path / "g.png").write_bytes(data[:33] + gama + data[33:])  # after IHDR (8 + 25 bytes)
    image = read_image(tmp_path / "g.png")
    assert image.encoding == "linear"
    np.testing.assert_array_equal(image.rgb[..., 0], (code / 65535).astype(np.float32))


# --- EXR --------------------------------------------------------------------------------------

def _exr(path, channels, tiles=None, compression="ZIP_COMPRESSION"):
    import OpenEXR

    header = {"compression": getattr(OpenEXR, compression), "type": OpenEXR.scanlineimage}
    if tiles is not None:
        description = OpenEXR.TileDescription()
        description.xSize, description.ySize = 16, 8
        description.mode, description.roundingMode = getattr(OpenEXR, tiles), OpenEXR.ROUND_DOWN
        header |= {"type": OpenEXR.tiledimage, "tiles": description}
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))
    return path


@pytest.mark.parametrize("compression", ["ZIP_COMPRESSION", "PIZ_COMPRESSION"])
@pytest.mark.parametrize("tiles", [None, "ONE_LEVEL", "MIPMAP_LEVELS", "RIPMAP_LEVELS"])
@pytest.mark.parametrize("dtype", [np.float16, np.float32])
def test_exr_reads_the_values_written(tmp_path, tiles, dtype, compression):
    """Mip- and ripmapped files as OpenEXR's Python writer makes them (the base level only): read
    in any compression."""
    rgb = (np.random.default_rng(5).random((37, 70, 3)) * 4).astype(dtype)
    variance = (rgb.astype(np.float32) ** 2 / 16).astype(dtype)
    channels = {c: np.ascontiguousarray(rgb[..., k]) for k, c in enumerate("RGB")}
    channels |= {f"variance.{c}": np.ascontiguousarray(variance[..., k]) for k, c in enumerate("RGB")}
    image = read_image(_exr(tmp_path / "a.exr", channels, tiles, compression), expected_size=(70, 37))
    np.testing.assert_array_equal(image.rgb, rgb.astype(np.float32))
    np.testing.assert_array_equal(image.variance, variance.astype(np.float32))
    assert image.rgb.dtype == np.float32 and image.format == "exr"
    assert (image.dtype, image.bits) == (("float16", 16) if dtype == np.float16 else ("float32", 32))


# --- PFM --------------------------------------------------------------------------------------

@pytest.mark.parametrize("order,scale", [("<f4", b"-1.0"), (">f4", b"1.0")])
@pytest.mark.parametrize("magic,c", [(b"PF", 3), (b"Pf", 1)])
def test_pfm_reads_both_byte_orders_bottom_row_first(tmp_path, order, scale, magic, c):
    a = np.random.default_rng(6).standard_normal((5, 4, c)).astype(np.float32) * 100
    (tmp_path / "a.pfm").write_bytes(magic + b"\n4 5\n" + scale + b"\n" + a[::-1].astype(order).tobytes())
    np.testing.assert_array_equal(read_image(tmp_path / "a.pfm").rgb, np.broadcast_to(a, (5, 4, 3)))
