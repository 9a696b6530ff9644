"""Reading and writing the images renderers produce (docs/conventions.md §Images).

Everything inside gi-oracle is linear, scene-referred radiance, float32 (H, W, 3), row 0 at the
top. `write_image` writes that to a file by its extension; `read_image` reads what any student
renderer writes and hands back linear radiance plus what the file said about itself, so that the
grader can allow for 8-bit quantisation and clipping.

Formats:
- OpenEXR (.exr): float32 R, G, B, plus `variance.R/G/B` when a variance image is given. Read: any
  channel layout (RGB, RGBA, Y, a single channel, layers such as `beauty.R`), half or float,
  single- or multi-part; `variance.*` / `var.*` layers become the variance image.
- PFM (.pfm): 'PF' colour or 'Pf' grey, float32, the scale's sign gives the byte order
  (negative: little-endian), rows stored bottom to top (Paul Debevec's definition).
- PNG (.png): sRGB-encoded and clipped, 8 bit or 16 bit. Read: grey, grey+alpha, RGB, RGBA,
  palette, 8 or 16 bit, interlaced (Adam7) or not. A gAMA chunk of 1.0 without an sRGB chunk marks linear data.
- PPM/PGM (.ppm, .pgm): P6/P5 binary and P3/P2 ascii, maxval up to 65535, sRGB-encoded.
- Radiance RGBE (.hdr, .pic): flat or run-length encoded scanlines, any of the eight
  orientations of the resolution line, EXPOSURE applied.
- JPEG, BMP, TIFF and TGA, by Pillow, as sRGB 8 bit. Pillow is handed only these formats
  (`formats=[...]`), each found from the file's first bytes (TGA, which has no magic number, from
  its suffix and a header that makes sense): never PostScript, EPS or PDF, whose plugins run
  Ghostscript on the file, nor any other plugin Pillow would pick by itself.
The format is found from the file's first bytes, so a misnamed file still reads (and a PostScript
file named render.png is refused as one). Pixels are decoded by maintained decoders once the header
has been checked here: PNG by Pillow, EXR by OpenEXR. PFM and PPM/PGM are a header and an array,
read by NumPy (Pillow rescales a maxval other than 255 and keeps 8 bits of 16-bit colour); Radiance
RGBE is decoded here, as neither Pillow nor OpenEXR reads it.

Files are untrusted (students hand them in): only a regular file is opened (a FIFO, a device, a
folder is refused without blocking), its header is read and checked before any pixel is decoded
(the size against `expected_size`, the scene's, and against MAX_PIXELS; the file's size against
what an image of that size can need; an EXR's parts and channels against 32 bytes a pixel), zlib
streams are inflated no further than the image needs (Pillow's decoder stops at the last scanline),
and pixels are converted a block of rows at a time, so that reading any file costs at most a few
float32 copies of the image it claims to be (1.2 GB for a 4096² EXR with variance, the worst case
at the cap).
"""

from __future__ import annotations

import dataclasses
import os
import io
import re
import stat
import struct
import zlib

import numpy as np


__all__ = ["Image", "ImageError", "ImageSizeError", "ImageHeader", "MAX_PIXELS", "read_image", "read_image_header", "write_image", "srgb_encode", "srgb_decode", "quantise_srgb"]


# ---------------------------------------------------------------------------------------------
# sRGB transfer function, IEC 61966-2-1:1999
# ---------------------------------------------------------------------------------------------

class ImageError(ValueError):
    """An image file that cannot be read or written; the message names the file and what is wrong."""


class ImageSizeError(ImageError):
    """An image of another size than the one asked for: `size` and `expected` are (width, height)."""

    def __init__(self, message, size, expected):
        super().__init__(message)
        self.size, self.expected = tuple(size), tuple(expected)


def srgb_encode(linear):
    """Linear → sRGB code value in [0, 1] (IEC 61966-2-1):
    V = 12.92·L for L ≤ 0.0031308, else V = 1.055·L^(1/2.4) − 0.055. Input is clipped to [0, 1]."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    v = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.where(x >= 1.0, 1.0, v)  # exactly 1 at the top, not 1 − 1e-16


def srgb_decode(encoded):
    """sRGB code value in [0, 1] → linear (IEC 61966-2-1):
    L = V/12.92 for V ≤ 0.04045, else L = ((V + 0.055)/1.055)^2.4. Input is clipped to [0, 1]."""
    v = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def quantise_srgb(linear, bits=8):
    """Linear radiance → the integer sRGB code values an image of `bits` bits stores
    (clip to [0, 1], encode, round to nearest)."""
    top = (1 << bits) - 1
    return np.rint(srgb_encode(linear) * top).astype(np.uint16 if bits > 8 else np.uint8)


# ---------------------------------------------------------------------------------------------
# The image as read
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Image:
    """An image as read from a file.

    rgb:       float32 (H, W, 3) linear radiance, row 0 at the top (grey files replicated).
    variance:  float32 (H, W, 3) per-pixel variance of the estimate, or None.
    encoding:  'linear' (EXR, PFM, HDR) or 'srgb' (PNG, PPM, ...): what the file stored.
    bits:      bits per sample in the file: 8, 16 or 32 (a half-float EXR has bits 16, dtype 'float16').
    dtype:     'uint8', 'uint16', 'float16', 'float32' or 'rgbe' (Radiance's shared exponent).
    format:    'exr', 'pfm', 'png', 'ppm', 'hdr' or Pillow's name for anything else.
    has_alpha: the file had an alpha channel (ignored for the radiance).
    channels:  the channel names found in the file, in its own words.
    alpha:     float32 (H, W) alpha or None.
    metadata:  the EXR header's own attributes (ints, floats, strings), e.g. {"spp": 256}.
    """

    rgb: np.ndarray
    variance: np.ndarray | None
    encoding: str
    bits: int
    format: str
    has_alpha: bool
    channels: tuple
    dtype: str = "float32"
    alpha: np.ndarray | None = None
    path: str = ""
    metadata: dict = dataclasses.field(default_factory=dict)

    @property
    def shape(self):
        return self.rgb.shape

    @property
    def quantisation_step(self):
        """One code value of the file's encoding (1/255 for 8 bit), or 0 for float data."""
        return 0.0 if self.encoding == "linear" or self.bits >= 32 else 1.0 / ((1 << self.bits) - 1)


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------

def write_image(path, rgb, variance=None, *, bits=None, metadata=None):
    """Write linear radiance `rgb` (H, W, 3) to `path`, the format chosen by its extension.

    .exr float32 R, G, B (+ variance.R/G/B); .pfm little-endian, bottom row first; .png sRGB
    8 bit (bits=16 for 16 bit); .ppm P6 sRGB 8 bit (bits=16 for maxval 65535); .hdr Radiance RGBE
    (run-length encoded). NaN or infinity raise ValueError: no file should ever hold one.
    metadata: {name: int | float | str} written as EXR header attributes (e.g. spp, method, seed).
    """
    path = os.fspath(path)
    rgb = _as_rgb(rgb, "rgb")
    if variance is not None:
        variance = _as_rgb(variance, "variance", like=rgb.shape)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".exr":
        _write_exr(path, rgb, variance, metadata or {})
    elif ext == ".pfm":
        _write_pfm(path, rgb)
    elif ext == ".png":
        _write_png(path, rgb, bits or 8)
    elif ext in (".ppm", ".pnm"):
        _write_ppm(path, rgb, bits or 8)
    elif ext in (".hdr", ".pic", ".rgbe"):
        _write_hdr(path, rgb)
    else:
        raise ValueError(f"{path}: unknown image extension {ext!r} (use .exr, .pfm, .png, .ppm or .hdr)")
    return path


def _as_rgb(a, what, like=None):
    a = np.asarray(a)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{what} must have shape (H, W, 3), got {a.shape}")
    if like is not None and a.shape != like:
        raise ValueError(f"{what} has shape {a.shape}, the image {like}")
    a = a.astype(np.float32)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} holds {int(np.sum(~np.isfinite(a)))} NaN or infinite values")
    return a


_EXR_STANDARD = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder", "pixelAspectRatio",
                 "screenWindowCenter", "screenWindowWidth", "type", "tiles", "name", "version", "chunkCount"}


def _write_exr(path, rgb, variance, metadata):
    import OpenEXR

    channels = {c: np.ascontiguousarray(rgb[..., k]) for k, c in enumerate("RGB")}
    if variance is not None:
        channels.update({f"variance.{c}": np.ascontiguousarray(variance[..., k]) for k, c in enumerate("RGB")})
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in metadata.items():
        if key in _EXR_STANDARD or not isinstance(value, (int, float, str)) or isinstance(value, bool):
            raise ValueError(f"EXR metadata {key!r}: an int, float or string under a non-standard name is needed")
        header[key] = value
    with OpenEXR.File(header, channels) as f:
        f.write(path)


def _write_pfm(path, rgb):
    h, w, _ = rgb.shape
    with open(path, "wb") as f:
        f.write(f"PF\n{w} {h}\n-1.0\n".encode("ascii"))  # negative scale: little-endian
        f.write(np.ascontiguousarray(rgb[::-1]).astype("<f4").tobytes())  # bottom row first


def _png_chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _write_png(path, rgb, bits):
    if bits not in (8, 16):
        raise ValueError("PNG bits must be 8 or 16")
    h, w, _ = rgb.shape
    code = quantise_srgb(rgb, bits).astype(">u2" if bits == 16 else np.uint8)
    rows = code.reshape(h, -1).view(np.uint8).reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()  # filter 0 on each row
    data = (b"\x89PNG\r\n\x1a\n"
            + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, 2, 0, 0, 0))
            + _png_chunk(b"sRGB", b"\x00")
            + _png_chunk(b"IDAT", zlib.compress(raw, 6))
            + _png_chunk(b"IEND", b""))
    with open(path, "wb") as f:
        f.write(data)


def _write_ppm(path, rgb, bits):
    if bits not in (8, 16):
        raise ValueError("PPM bits must be 8 or 16")
    h, w, _ = rgb.shape
    code = quantise_srgb(rgb, bits).astype(">u2" if bits == 16 else np.uint8)
    with open(path, "wb") as f:
        f.write(f"P6\n{w} {h}\n{(1 << bits) - 1}\n".encode("ascii"))
        f.write(code.tobytes())


def _rgbe_encode(rgb):
    """Ward's shared-exponent pixel: m·2^e = max(R, G, B), each channel stored as ⌊v·256/2^e⌋."""
    rgb = np.maximum(rgb.astype(np.float64), 0.0)
    peak = rgb.max(axis=-1)
    mant, exp = np.frexp(peak)
    out = np.zeros(rgb.shape[:-1] + (4,), np.uint8)
    ok = peak >= 1e-32
    scale = np.where(ok, mant * 256.0 / np.where(ok, peak, 1.0), 0.0)
    out[..., :3] = np.clip(np.floor(rgb * scale[..., None]), 0, 255).astype(np.uint8)
    out[..., 3] = np.where(ok, np.clip(exp + 128, 0, 255), 0).astype(np.uint8)
    return out


def _rle_component(values):
    """Radiance's new-style run-length code for one component of one scanline."""
    out = bytearray()
    n, i = len(values), 0
    while i < n:
        run = 1
        while i + run < n and run < 127 and values[i + run] == values[i]:
            run += 1
        if run >= 4:
            out += bytes((128 + run, values[i]))
            i += run
            continue
        j = i  # a literal stretch, up to the next run of 4 or 128 values
        while j < n and j - i < 128:
            if j + 3 < n and values[j] == values[j + 1] == values[j + 2] == values[j + 3]:
                break
            j += 1
        out.append(j - i)
        out += bytes(values[i:j])
        i = j
    return bytes(out)


def _write_hdr(path, rgb):
    h, w, _ = rgb.shape
    pixels = _rgbe_encode(rgb)
    with open(path, "wb") as f:
        f.write(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n" + f"-Y {h} +X {w}\n".encode("ascii"))
        for row in pixels:
            if 8 <= w < 32768:
                f.write(bytes((2, 2, w >> 8, w & 255)))
                for k in range(4):
                    f.write(_rle_component(row[:, k].tobytes()))
            else:
                f.write(row.tobytes())


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------

# The caps that keep a hostile file from costing more than the image it claims to be: every
# header is read and checked before any pixel is decoded.
MAX_PIXELS = 1 << 24  # 16.8 Mpx (4096 × 4096): far above any scene graded, far below 2 GiB to read
_HEAD_BYTES = 1 << 20  # headers are looked for in the file's first MiB (an EXR's in its first 16 MiB)
_EXR_HEAD_BYTES = 16 << 20
_SLACK_BYTES = 16 << 20  # what a file may carry besides its pixels (metadata, previews, comments)
_EXR_BYTES_PER_PIXEL = 32  # all parts' channels together: RGBA + variance + a few AOVs in float32


@dataclasses.dataclass(frozen=True)
class ImageHeader:
    """What a file says about itself before any pixel is decoded.

    size: (width, height) of the image as read (an EXR's display window), or None where only the
    decoder knows (formats read by Pillow: checked after opening, before loading).
    max_bytes: the largest file an honest image of that size can be (pixels, compression overhead
    and metadata); a larger one is refused unread."""

    format: str
    size: tuple | None
    max_bytes: int
    decoded_bytes: int = 0  # what the decoder allocates where it may exceed the size (an EXR's parts)
    pillow: str = ""  # for format 'pillow': the one Pillow format the file may be opened as


def read_image(path, *, expected_size=None, max_pixels=MAX_PIXELS) -> Image:
    """Read an image file as linear radiance (see the module docstring for what is understood).

    expected_size: (width, height) the image must have (the scene's): checked against the header,
    before any pixel is decoded. max_pixels: the most pixels read (MAX_PIXELS, 16.8 Mpx). Only a
    regular file is opened (a FIFO, a device or a folder is refused without blocking), and no
    more of it is read than an image of its header's size can need.

    Raises ImageError naming the file and what is wrong with it."""
    path = os.fspath(path)
    with _open_regular_file(path) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(min(size, _HEAD_BYTES))
        if not head:
            raise ImageError(f"{path}: empty file")
        if head[:4] == _EXR_MAGIC and size > len(head):
            head += f.read(min(size, _EXR_HEAD_BYTES) - len(head))
        try:
            header = _probe(head, path, max_pixels)
            _check_header(header, path, size, expected_size, max_pixels)
            data = head + f.read(size - len(head))
            if header.format == "pillow":  # the size is known once open: checked before loading
                image = _read_pillow(data, path, lambda wh: _check_size(wh, path, expected_size, max_pixels),
                                     header.pillow)
            else:
                image = _READERS[header.format](data, path)
        except ImageError:
            raise
        except (ValueError, OSError, EOFError, struct.error, zlib.error, IndexError, KeyError, TypeError) as e:
            raise ImageError(f"{path}: unreadable image ({type(e).__name__}: {e})") from e
    image = dataclasses.replace(image, path=path)
    if image.rgb.size == 0:
        raise ImageError(f"{path}: the image has no pixels")
    return image


def read_image_header(path) -> ImageHeader:
    """The header of an image file (its format and size), without decoding a pixel."""
    path = os.fspath(path)
    with _open_regular_file(path) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(min(size, _EXR_HEAD_BYTES))
    if not head:
        raise ImageError(f"{path}: empty file")
    try:
        return _probe(head, path, MAX_PIXELS)
    except ImageError:
        raise
    except (ValueError, struct.error, IndexError, KeyError, TypeError) as e:
        raise ImageError(f"{path}: unreadable image header ({type(e).__name__}: {e})") from e


class _open_regular_file:
    """A regular file opened for reading, or ImageError: stat before open (a FIFO would block the
    open itself), open with O_NONBLOCK, and fstat the descriptor (the path may have changed)."""

    def __init__(self, path):
        try:
            st = os.stat(path)
        except FileNotFoundError:
            raise ImageError(f"{path}: no such file") from None
        except OSError as e:
            raise ImageError(f"{path}: cannot be read ({e.strerror})") from None
        _require_regular(st, path)
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
                         | getattr(os, "O_CLOEXEC", 0))
        except OSError as e:
            raise ImageError(f"{path}: cannot be opened ({e.strerror})") from None
        self.file = os.fdopen(fd, "rb")
        try:
            _require_regular(os.fstat(fd), path)
        except ImageError:
            self.file.close()
            raise

    def __enter__(self):
        return self.file

    def __exit__(self, *exc):
        self.file.close()


def _require_regular(st, path):
    if stat.S_ISDIR(st.st_mode):
        raise ImageError(f"{path}: is a folder, not an image")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode) or
                stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a file")
        raise ImageError(f"{path}: is {kind}, not a regular image file")


def _check_header(header, path, file_size, expected_size, max_pixels):
    if header.size is not None:
        _check_size(header.size, path, expected_size, max_pixels)
    if header.decoded_bytes > max_pixels * _EXR_BYTES_PER_PIXEL:
        raise ImageError(f"{path}: its parts and channels would take {header.decoded_bytes} bytes to decode, "
                         f"more than {max_pixels * _EXR_BYTES_PER_PIXEL} (the data window or channel list is too large)")
    if file_size > header.max_bytes:
        raise ImageError(f"{path}: {file_size} bytes, more than an image of its header's size can need "
                         f"({header.max_bytes})")


def _check_size(size, path, expected_size, max_pixels):
    w, h = size
    if expected_size is not None and (w, h) != tuple(expected_size):
        ew, eh = expected_size
        words = " (width and height swapped)" if (w, h) == (eh, ew) else ""
        raise ImageSizeError(f"{path}: the image is {w}×{h} pixels, the scene asks for {ew}×{eh}{words}",
                             (w, h), (ew, eh))
    if w * h > max_pixels:
        raise ImageError(f"{path}: the image is {w}×{h} pixels, more than the {max_pixels} pixels "
                         f"gi-oracle reads")


def _probe(head, path, max_pixels) -> ImageHeader:
    """The format (from the first bytes, so a misnamed file still reads) and the header."""
    if head[:4] == _EXR_MAGIC:
        return _exr_header(head, path)
    if head[:8] == _PNG_MAGIC:
        return _png_header(head, path)
    if head[:2] in (b"PF", b"Pf") and head[2:3].isspace():
        magic, w, h, _, _ = _pfm_header(head, path)
        return ImageHeader("pfm", (w, h), w * h * (3 if magic == "PF" else 1) * 4 + _SLACK_BYTES)
    if head[:1] == b"P" and head[1:2] in b"123456" and head[2:3].isspace():
        magic, w, h, maxval, _ = _pnm_header(head, path)
        count = w * h * (3 if magic in ("P3", "P6") else 1)
        per_value = 24 if magic in ("P2", "P3") else (1 if maxval < 256 else 2)  # ascii: digits, spaces
        return ImageHeader("ppm", (w, h), count * per_value + _SLACK_BYTES)
    if head.startswith(b"#?"):
        (_, columns, n1, _, _, n2), _ = _hdr_resolution(head, path)
        return ImageHeader("hdr", (n1, n2) if columns == b"X" else (n2, n1), 2 * n1 * n2 * 4 + _SLACK_BYTES)
    pillow = _pillow_format(head, path)
    if pillow is None:
        raise ImageError(f"{path}: not an image format gi-oracle reads ({_what_it_is(head)}; EXR, PFM, PNG, PPM, "
                         f"Radiance HDR, JPEG, BMP, TIFF and TGA are read)")
    return ImageHeader("pillow", None, 8 * max_pixels + _SLACK_BYTES, pillow=pillow)


# Pillow decodes these and nothing else: a plugin picked by Pillow itself may call out (EPS and PS
# run Ghostscript on the file; PDF, XVThumb, ... are none of a renderer's outputs).
_PILLOW_MAGIC = ((b"\xff\xd8\xff", "JPEG"), (b"BM", "BMP"), (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"))
_TGA_TYPES = {1, 2, 3, 9, 10, 11}  # colour-mapped, true-colour, grey; raw or run-length encoded
_TGA_DEPTHS = {8, 15, 16, 24, 32}


def _pillow_format(head, path):
    """The Pillow format name of an allowed file (from its first bytes), or None."""
    for magic, name in _PILLOW_MAGIC:
        if head.startswith(magic):
            return name
    if str(path).lower().endswith((".tga", ".tpic", ".icb", ".vda", ".vst")) and len(head) >= 18:
        colour_map, kind, depth = head[1], head[2], head[16]
        if colour_map in (0, 1) and kind in _TGA_TYPES and depth in _TGA_DEPTHS:
            return "TGA"
    return None


def _what_it_is(head):
    """What a refused file looks like, in a few words, for the message."""
    for magic, words in ((b"%!PS", "PostScript"), (b"\xc5\xd0\xd3\xc6", "EPS"), (b"%PDF", "PDF"),
                         (b"GIF8", "GIF"), (b"PK\x03\x04", "a ZIP archive"), (b"RIFF", "RIFF (WebP?)")):
        if head.startswith(magic):
            return f"it is {words}"
    return f"its first bytes are {head[:8]!r}"


def _grey_to_rgb(a):
    return np.repeat(a[..., None], 3, axis=2) if a.ndim == 2 else a


_DECODE_BLOCK = 1 << 20  # values decoded at a time: no float64 copy of a whole image is held


def _code_values_to_float(code, top, encoding):
    """Integer code values (H, W, C) → float32 radiance: sRGB-decoded code/top (IEC 61966-2-1),
    or code/top for linear data, a block of rows at a time."""
    out = np.empty(code.shape, np.float32)
    rows = max(1, _DECODE_BLOCK // max(1, code[0].size))
    for j in range(0, code.shape[0], rows):
        v = code[j:j + rows] / top
        out[j:j + rows] = srgb_decode(v) if encoding == "srgb" else v
    return out


# --- OpenEXR --------------------------------------------------------------------------------

_EXR_MAGIC = b"\x76\x2f\x31\x01"
_EXR_TYPE_BYTES = {0: 4, 1: 2, 2: 4}  # UINT, HALF, FLOAT
_EXR_MULTIPART, _EXR_DEEP = 0x1000, 0x800


def _exr_header(head, path) -> ImageHeader:
    """The parts' data and display windows and channels, read from the header attributes
    (name\\0 type\\0 size value ..., an empty name ending a header; OpenEXR file layout §2)."""
    def fail(why):
        return ImageError(f"{path}: not a readable OpenEXR file ({why})")

    parts, flags, _ = _exr_parts(head, path)
    if not parts:
        raise fail("no header")
    decoded, size = 0, None
    for attrs in parts:
        kind = attrs.get("type", ("string", b""))[1].rstrip(b"\0").decode("latin-1")
        if kind.startswith("deep") or flags & _EXR_DEEP:
            raise ImageError(f"{path}: the EXR file holds deep image data (deep images are not supported)")
        windows = []
        for key in ("dataWindow", "displayWindow"):
            value = attrs.get(key, ("", b""))[1]
            if len(value) != 16:
                raise fail(f"no {key}")
            x0, y0, x1, y1 = struct.unpack("<4i", value)
            if x1 < x0 or y1 < y0:
                raise fail(f"empty {key} ({x0}, {y0})–({x1}, {y1})")
            windows.append((x1 - x0 + 1, y1 - y0 + 1))
        channels = _exr_channel_bytes(attrs.get("channels", ("", b""))[1])
        (dw, dh), display = windows
        decoded += dw * dh * channels
        if size is None and channels:
            size = display
    if size is None:
        raise ImageError(f"{path}: the EXR file has no flat image part (deep images are not supported)")
    return ImageHeader("exr", size, 2 * decoded + _SLACK_BYTES, decoded_bytes=decoded)


def _exr_parts(head, path):
    """([{attribute: (type, bytes, offset of the bytes)}] of each part's header, the version flags,
    and the offset just past the headers: name\\0 type\\0 size value ..., an empty name ending a
    header; a multi-part file's list ends with an empty header (OpenEXR file layout §2))."""
    def fail(why):
        return ImageError(f"{path}: not a readable OpenEXR file ({why})")

    def cstring(i):
        end = head.find(b"\0", i, i + 256)
        if end < 0:
            raise fail("header truncated")
        return head[i:end].decode("latin-1"), end + 1

    if len(head) < 8:
        raise fail("header truncated")
    flags = struct.unpack_from("<I", head, 4)[0]
    i, parts = 8, []
    while True:
        attrs = {}
        while True:
            name, i = cstring(i)
            if not name:
                break
            kind, i = cstring(i)
            if i + 4 > len(head):
                raise fail("header truncated")
            n = struct.unpack_from("<i", head, i)[0]
            if n < 0 or i + 4 + n > len(head):
                raise fail(f"attribute {name!r} truncated")
            attrs[name] = (kind, head[i + 4:i + 4 + n], i + 4)
            i += 4 + n
        if not attrs:
            break
        parts.append(attrs)
        if not flags & _EXR_MULTIPART:
            break
    return parts, flags, i


def _exr_channel_bytes(chlist):
    """Bytes per pixel of a chlist attribute: (name\\0, pixel type, pLinear, 3 reserved, x and y
    sampling) per channel, an empty name at the end."""
    total, i = 0, 0
    while i < len(chlist) and chlist[i] != 0:
        end = chlist.index(b"\0", i)
        pixel_type = struct.unpack_from("<i", chlist, end + 1)[0]
        total += _EXR_TYPE_BYTES.get(pixel_type, 4)
        i = end + 17
    return total


_VARIANCE_LAYERS = ("variance", "var", "variances")
_PREFERRED_LAYERS = ("", "rgba", "rgb", "beauty", "combined", "color", "colour", "image", "main")


def _split_channel(name):
    prefix, _, base = name.rpartition(".")
    return prefix, base


def _is_variance_layer(prefix):
    return prefix.rpartition(".")[2].lower() in _VARIANCE_LAYERS


def _pick_layer(layers):
    """The layer that holds the picture: the unnamed one, else a conventional name, else the first."""
    def rank(prefix):
        last = prefix.rpartition(".")[2].lower()
        return (_PREFERRED_LAYERS.index(last) if last in _PREFERRED_LAYERS else len(_PREFERRED_LAYERS))
    return min(layers, key=lambda p: (rank(p), len(p)))


def _layer_rgb(pixels, members):
    """(H, W, 3) from a layer's channels {'R': name, ...}, or a grey channel, or None."""
    if all(c in members for c in "RGB"):
        return np.stack([pixels[members[c]] for c in "RGB"], axis=-1), [members[c] for c in "RGB"]
    for grey in ("Y", "L", "I", "GREY", "GRAY", "V"):
        if grey in members:
            return _grey_to_rgb(pixels[members[grey]]), [members[grey]]
    return None, None


def _read_exr(content, path):
    try:
        pixels, sampling, header = _exr_pixels(content, path)
    except ImageError:
        one_level = _exr_as_one_level(content, path)  # None: not a file the fallback reads
        if one_level is None:
            raise
        pixels, sampling, header = _exr_pixels(one_level, path)
    display = header.get("displayWindow")
    data = header.get("dataWindow")
    names = tuple(pixels)
    if any(s != (1, 1) for s in sampling.values()):
        raise ImageError(f"{path}: subsampled EXR channels (luminance/chroma) are not supported: "
                         f"write full-resolution R, G, B")

    layers = {}
    for name in names:
        prefix, base = _split_channel(name)
        layers.setdefault(prefix, {})[base.upper()] = name

    # The picture: a layer with R, G, B (or a grey channel), not a variance layer.
    candidates = {p: m for p, m in layers.items() if not _is_variance_layer(p)}
    colour = {p: m for p, m in candidates.items() if all(c in m for c in "RGB")}
    grey = {p: m for p, m in candidates.items() if any(g in m for g in ("Y", "L", "I", "GREY", "GRAY", "V"))}
    if colour:
        layer = _pick_layer(colour)
    elif grey:
        layer = _pick_layer(grey)
    elif len(names) == 1:
        layer, candidates = "", {"": {"Y": names[0]}}
    else:
        raise ImageError(f"{path}: no R, G, B (or Y) channels among {list(names)}")
    members = candidates[layer]
    rgb, used = _layer_rgb(pixels, members)
    first = pixels[used[0]]
    dtype = {np.dtype(np.float16): "float16", np.dtype(np.float32): "float32",
             np.dtype(np.uint32): "uint32"}.get(first.dtype, str(first.dtype))
    bits = 16 if dtype == "float16" else 32
    alpha = pixels[members["A"]].astype(np.float32) if "A" in members else None

    variance = None
    for prefix, m in layers.items():
        if _is_variance_layer(prefix) or (prefix == layer and "VARIANCE" in m):
            if prefix == layer:
                variance = _grey_to_rgb(pixels[m["VARIANCE"]])
            else:
                variance, _ = _layer_rgb(pixels, m)
            if variance is not None:
                break

    rgb = rgb.astype(np.float32)
    if variance is not None:
        variance = variance.astype(np.float32)
    if display is not None and data is not None:
        rgb, variance, alpha = (_place_in_display_window(a, data, display) for a in (rgb, variance, alpha))
    metadata = {k: v for k, v in header.items()
                if k not in _EXR_STANDARD and isinstance(v, (int, float, str)) and not isinstance(v, bool)}
    return Image(rgb=rgb, variance=variance, encoding="linear", bits=bits, dtype=dtype, format="exr",
                 has_alpha=alpha is not None, channels=names, alpha=alpha, metadata=metadata)


def _exr_pixels(content, path):
    """({channel: (H, W) array}, {channel: sampling}, header) of the first flat part, by OpenEXR."""
    import OpenEXR

    try:
        f = OpenEXR.File(io.BytesIO(content), separate_channels=True)
    except Exception as e:  # OpenEXR raises a bare RuntimeError on damaged files
        raise ImageError(f"{path}: not a readable OpenEXR file ({e})") from e
    with f:
        for part in f.parts:
            header = dict(part.header)  # the file clears its dicts when it closes
            if str(header.get("type", "")).endswith(("deepscanline", "deeptile")):
                continue
            pixels = {name: np.array(ch.pixels) for name, ch in part.channels.items()}
            sampling = {name: (ch.xSampling, ch.ySampling) for name, ch in part.channels.items()}
            if pixels:
                return pixels, sampling, header
    # the header (read first) said flat: the pixels are what is missing
    raise ImageError(f"{path}: the EXR file is truncated or damaged: its header reads, but no pixels do")


_EXR_TILED = 0x200  # version flag of a single-part tiled file
_EXR_ONE_LEVEL = 0


def _exr_as_one_level(content, path):
    """A single-part mipmapped or ripmapped EXR whose smaller levels were never written (as OpenEXR's
    own Python writer makes them), whose chunk table OpenEXR's reader then refuses: the same bytes
    with the tile description's level mode set to ONE_LEVEL, so that OpenEXR reads the base level,
    the first entries of the table (OpenEXR file layout: tiledesc = x size, y size, then one byte
    level mode + 16 × rounding mode). None for any other file."""
    try:
        parts, flags, _ = _exr_parts(content, path)
    except ImageError:
        return None
    if flags & _EXR_MULTIPART or len(parts) != 1 or not flags & _EXR_TILED:
        return None
    kind, value, at = parts[0].get("tiles", ("", b"", 0))
    if kind != "tiledesc" or len(value) != 9 or value[8] & 0x0F == _EXR_ONE_LEVEL:
        return None
    relabelled = bytearray(content)
    relabelled[at + 8] = value[8] & 0xF0 | _EXR_ONE_LEVEL
    return bytes(relabelled)


def _place_in_display_window(a, data, display):
    """EXR's data window may be a sub-rectangle of the display window: pad with zeros (no radiance)."""
    if a is None:
        return None
    (dx0, dy0), (dx1, dy1) = (np.asarray(v) for v in data)
    (wx0, wy0), (wx1, wy1) = (np.asarray(v) for v in display)
    if (dx0, dy0, dx1, dy1) == (wx0, wy0, wx1, wy1):
        return a
    out = np.zeros((wy1 - wy0 + 1, wx1 - wx0 + 1) + a.shape[2:], a.dtype)
    ys, xs = slice(max(dy0, wy0), min(dy1, wy1) + 1), slice(max(dx0, wx0), min(dx1, wx1) + 1)
    out[ys.start - wy0:ys.stop - wy0, xs.start - wx0:xs.stop - wx0] = \
        a[ys.start - dy0:ys.stop - dy0, xs.start - dx0:xs.stop - dx0]
    return out


# --- PFM ------------------------------------------------------------------------------------

def _header_tokens(data, count, path):
    """The first `count` whitespace-separated header tokens (skipping '#' comments) and the offset
    just past the single whitespace character that ends the last one."""
    tokens, i, n = [], 0, len(data)
    while len(tokens) < count:
        while i < n and data[i:i + 1].isspace():
            i += 1
        if i < n and data[i:i + 1] == b"#":
            while i < n and data[i:i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while j < n and not data[j:j + 1].isspace() and data[j:j + 1] != b"#":
            j += 1
        if j == i:
            raise ImageError(f"{path}: truncated header")
        tokens.append(data[i:j].decode("ascii", "replace"))
        i = j
    if i >= n:
        raise ImageError(f"{path}: no pixel data after the header")
    return tokens, i + 1


def _pfm_header(data, path):
    """(magic, width, height, scale, offset of the pixels) of a PFM file."""
    (magic, w, h, scale), offset = _header_tokens(data, 4, path)
    try:
        w, h, scale = int(w), int(h), float(scale)
    except ValueError:
        raise ImageError(f"{path}: bad PFM header (width {w!r}, height {h!r}, scale {scale!r})") from None
    if w <= 0 or h <= 0 or scale == 0 or not np.isfinite(scale):
        raise ImageError(f"{path}: bad PFM header (width {w}, height {h}, scale {scale})")
    return magic, w, h, scale, offset


def _read_pfm(data, path):
    magic, w, h, scale, offset = _pfm_header(data, path)
    c = 3 if magic == "PF" else 1
    need = w * h * c * 4
    body = data[offset:]
    if len(body) < need:
        raise ImageError(f"{path}: PFM data too short ({len(body)} bytes, {need} expected for {w}x{h}x{c})")
    if len(body) > need and body[:1] == b"\n" and data[offset - 1:offset] == b"\r":
        body = body[1:]  # the header ended with "\r\n"
    a = np.frombuffer(body[:need], dtype="<f4" if scale < 0 else ">f4").reshape(h, w, c)[::-1]
    rgb = _grey_to_rgb(a[..., 0]) if c == 1 else a
    return Image(rgb=np.ascontiguousarray(rgb, dtype=np.float32), variance=None, encoding="linear", bits=32,
                 dtype="float32", format="pfm", has_alpha=False, channels=("R", "G", "B") if c == 3 else ("Y",))


# --- PPM / PGM ------------------------------------------------------------------------------

def _pnm_header(data, path):
    """(magic, width, height, maxval, offset of the pixels) of a PPM/PGM file."""
    magic = data[:2].decode("ascii")
    if magic in ("P1", "P4"):
        raise ImageError(f"{path}: a 1-bit PBM bitmap holds no radiance")
    (magic, w, h, maxval), offset = _header_tokens(data, 4, path)
    try:
        w, h, maxval = int(w), int(h), int(maxval)
    except ValueError:
        raise ImageError(f"{path}: bad {magic} header") from None
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise ImageError(f"{path}: bad {magic} header (width {w}, height {h}, maxval {maxval})")
    return magic, w, h, maxval, offset


def _ascii_values(body, count, path, shape, maxval):
    """The first `count` whitespace-separated integers of `body`, parsed a block at a time (a
    list of every token of a large file would take 40 bytes a value); one beyond int64 is out of
    0..maxval, not an OverflowError."""
    out = np.empty(count, np.int64)
    n, i = 0, 0
    while n < count and i < len(body):
        j = min(len(body), i + _DECODE_BLOCK)
        while j < len(body) and not body[j:j + 1].isspace():
            j += 1  # end the block between two values
        tokens = body[i:j].split()[:count - n]
        try:
            out[n:n + len(tokens)] = np.array(tokens, dtype=np.int64) if tokens else []
        except OverflowError:
            raise ImageError(f"{path}: values outside 0..{maxval} (a number beyond 64 bits)") from None
        n, i = n + len(tokens), j
    if n < count:
        raise ImageError(f"{path}: {n} values, {count} expected for {shape}")
    return out


def _read_pnm(data, path):
    magic, w, h, maxval, offset = _pnm_header(data, path)
    c = 3 if magic in ("P3", "P6") else 1
    count = w * h * c
    if magic in ("P3", "P2"):
        a = _ascii_values(data[offset:], count, path, f"{w}x{h}x{c}", maxval)
        if a.max(initial=0) > maxval or a.min(initial=0) < 0:
            raise ImageError(f"{path}: values outside 0..{maxval}")
        a = a.astype(np.uint16)
    else:
        width = 1 if maxval < 256 else 2
        body = data[offset:offset + count * width]
        if len(body) < count * width:
            raise ImageError(f"{path}: pixel data too short ({len(body)} bytes, {count * width} expected)")
        a = np.frombuffer(body, dtype=np.uint8 if width == 1 else ">u2")
        if a.max(initial=0) > maxval:
            raise ImageError(f"{path}: values outside 0..{maxval}")
    a = a.reshape(h, w, c)
    bits = 8 if maxval < 256 else 16
    rgb = _code_values_to_float(a, maxval, "srgb")
    rgb = _grey_to_rgb(rgb[..., 0]) if c == 1 else rgb
    return Image(rgb=rgb, variance=None, encoding="srgb", bits=bits, dtype=f"uint{bits}", format="ppm",
                 has_alpha=False, channels=("R", "G", "B") if c == 3 else ("Y",))


# --- PNG ------------------------------------------------------------------------------------

def _png_chunks(data, path):
    i = 8
    while i + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[i:i + 8])
        body = data[i + 8:i + 8 + length]
        if len(body) < length:
            raise ImageError(f"{path}: PNG chunk {kind!r} truncated")
        yield kind, body
        if kind == b"IEND":
            return
        i += 12 + length


_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # by colour type: grey, RGB, palette, grey+alpha, RGBA
# Pillow's PNG modes keep 16-bit grey whole (I;16) but only the top byte of 16-bit colour: its
# decoder is asked for the bytes instead, grey+alpha's four as one RGBA pixel, colour's high and
# low bytes in two passes (the ;16B and ;16L unpackers).
_PNG16_RAWMODES = {0: (None,), 2: ("RGB;16B", "RGB;16L"), 4: ("RGBA",), 6: ("RGBA;16B", "RGBA;16L")}


def _png_header(head, path) -> ImageHeader:
    """IHDR, which the PNG spec puts first: width, height, bit depth, colour type, interlace."""
    if head[12:16] != b"IHDR":
        raise ImageError(f"{path}: PNG without an IHDR chunk")
    if len(head) < 33:
        raise ImageError(f"{path}: PNG chunk b'IHDR' truncated")
    w, h, depth, colour_type = struct.unpack_from(">IIBB", head, 16)
    c = _PNG_CHANNELS.get(colour_type, 4)
    raw = _png_raw_bytes(w, h, c, depth)
    return ImageHeader("png", (w, h), 2 * raw + _SLACK_BYTES)


def _png_raw_bytes(w, h, c, depth):
    """The decompressed image data: one filter byte and ⌈w·c·depth/8⌉ bytes per scanline."""
    return h * (1 + (w * c * depth + 7) // 8)


def _pillow_png(data, rawmode=None):
    """The pixels of a PNG as Pillow's decoder leaves them (unfiltered, de-interlaced), with
    `rawmode` in place of the one its mode implies. Pillow inflates a scanline at a time and stops
    at the image's last: a zlib bomb is never inflated beyond it."""
    from PIL import Image as PILImage

    im = PILImage.open(io.BytesIO(data), formats=["PNG"])  # from memory: no file left open once loaded
    if rawmode is not None:
        im.tile = [tile._replace(args=rawmode) for tile in im.tile]
    im.load()
    return im


def _png_code_values_16(data, colour_type):
    """(H, W, C) uint16 sample values of a 16-bit PNG, exactly as stored."""
    planes = [np.asarray(_pillow_png(data, rawmode)) for rawmode in _PNG16_RAWMODES[colour_type]]
    if colour_type == 0:
        return planes[0][..., None].astype(np.uint16)
    if colour_type == 4:  # Y high, Y low, A high, A low
        return np.ascontiguousarray(planes[0]).view(">u2").astype(np.uint16)
    high, low = planes
    return high.astype(np.uint16) << 8 | low


def _read_png(data, path):
    chunks = list(_png_chunks(data, path))
    if not chunks or chunks[0][0] != b"IHDR":
        raise ImageError(f"{path}: PNG without an IHDR chunk")
    _, _, depth, colour_type, _, _, _ = struct.unpack(">IIBBBBB", chunks[0][1][:13])
    kinds = {k for k, _ in chunks}
    encoding = "srgb"
    gamma = [struct.unpack(">I", b[:4])[0] / 100000.0 for k, b in chunks if k == b"gAMA" and len(b) >= 4]
    if gamma and b"sRGB" not in kinds and b"iCCP" not in kinds and abs(gamma[0] - 1.0) < 0.01:
        encoding = "linear"  # gAMA 1.0: the file says its values are linear
    if depth == 16 and colour_type in (0, 2, 4, 6):
        if b"IDAT" not in kinds:
            raise ImageError(f"{path}: PNG without image data")
        code = _png_code_values_16(data, colour_type)
        c, top, bits = code.shape[2], 65535, 16
    else:
        im = _pillow_png(data)
        has_alpha = "A" in im.getbands() or "transparency" in im.info
        grey = im.mode in ("1", "L", "LA", "I", "I;16")
        mode = ("LA" if has_alpha else "L") if grey else ("RGBA" if has_alpha else "RGB")
        code = np.asarray(im.convert(mode))
        code = code[..., None] if code.ndim == 2 else code
        c, top, bits = code.shape[2], 255, 8
    colour = _code_values_to_float(code[..., :3] if c >= 3 else code[..., :1], top, encoding)
    colour = colour if c >= 3 else _grey_to_rgb(colour[..., 0])
    alpha = (code[..., -1] / top).astype(np.float32) if c in (2, 4) else None
    names = {1: ("Y",), 2: ("Y", "A"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[c]
    return Image(rgb=colour, variance=None, encoding=encoding, bits=bits, dtype=f"uint{bits}", format="png",
                 has_alpha=alpha is not None, channels=names, alpha=alpha)


# --- Radiance RGBE --------------------------------------------------------------------------

# IEC 61966-2-1 XYZ (D65) → linear sRGB.
_XYZ_TO_LINEAR_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])

_RESOLUTION = re.compile(rb"([-+])([XY])\s+(\d+)\s+([-+])([XY])\s+(\d+)")


def _rle_scanline(data, pos, width, path):
    """One scanline of RGBE pixels at data[pos:], flat, new-style RLE or old-style RLE.
    Returns (pixels (width, 4) uint8, new position)."""
    head = data[pos:pos + 4]
    if len(head) < 4:
        raise ImageError(f"{path}: Radiance data truncated")
    if 8 <= width < 32768 and head[0] == 2 and head[1] == 2 and not head[2] & 0x80:
        if (head[2] << 8 | head[3]) != width:
            raise ImageError(f"{path}: Radiance scanline length {head[2] << 8 | head[3]} is not the width {width}")
        pos += 4
        line = np.empty((4, width), np.uint8)
        for k in range(4):
            x = 0
            while x < width:
                if pos >= len(data):
                    raise ImageError(f"{path}: Radiance data truncated")
                count = data[pos]
                if count > 128:
                    count -= 128
                    if x + count > width:
                        raise ImageError(f"{path}: bad Radiance run length")
                    line[k, x:x + count] = data[pos + 1]
                    pos += 2
                else:
                    if count == 0 or x + count > width or pos + 1 + count > len(data):
                        raise ImageError(f"{path}: bad Radiance run length")
                    line[k, x:x + count] = np.frombuffer(data, np.uint8, count, pos + 1)
                    pos += 1 + count
                x += count
        return line.T, pos
    # Flat pixels, possibly with old-style runs (1, 1, 1, n: repeat the previous pixel n << shift times).
    line = np.empty((width, 4), np.uint8)
    x, shift = 0, 0
    while x < width:
        px = data[pos:pos + 4]
        if len(px) < 4:
            raise ImageError(f"{path}: Radiance data truncated")
        pos += 4
        if px[0] == 1 and px[1] == 1 and px[2] == 1 and x > 0:
            n = px[3] << shift
            if x + n > width:
                raise ImageError(f"{path}: bad Radiance run length")
            line[x:x + n] = line[x - 1]
            x += n
            shift += 8
        else:
            line[x] = np.frombuffer(px, np.uint8)
            x += 1
            shift = 0
    return line, pos


def _hdr_resolution(data, path):
    """The resolution line of a Radiance picture, ((sign, axis, n, sign, axis, n), the offset of
    the scanlines), and where its header ends."""
    end = data.find(b"\n\n")
    if not (data.startswith(b"#?RADIANCE") or data.startswith(b"#?RGBE")) and end < 0:
        raise ImageError(f"{path}: not a Radiance picture")
    if end < 0:
        raise ImageError(f"{path}: Radiance header never ends (no blank line)")
    nl = data.find(b"\n", end + 2)
    m = _RESOLUTION.fullmatch(data[end + 2:nl].strip()) if nl > 0 else None
    if not m or m.group(2) == m.group(5):
        raise ImageError(f"{path}: bad Radiance resolution line {data[end + 2:nl][:40]!r}")
    s1, a1, n1, s2, a2, n2 = m.groups()
    return (s1, a1, int(n1), s2, a2, int(n2)), nl + 1


def _read_hdr(data, path):
    (s1, a1, n1, s2, a2, n2), pos = _hdr_resolution(data, path)
    header = data[:data.find(b"\n\n")].decode("ascii", "replace").splitlines()
    exposure, fmt = 1.0, "32-bit_rle_rgbe"
    colorcorr = np.ones(3)
    for line in header[1:]:
        key, _, value = line.partition("=")
        key = key.strip().upper()
        try:
            if key == "FORMAT":
                fmt = value.strip()
            elif key == "EXPOSURE":
                exposure *= float(value)
            elif key == "COLORCORR":
                colorcorr *= np.array([float(v) for v in value.split()[:3]])
        except ValueError:
            raise ImageError(f"{path}: bad header line {line!r}") from None
    if fmt not in ("32-bit_rle_rgbe", "32-bit_rle_xyze"):
        raise ImageError(f"{path}: unknown Radiance FORMAT {fmt!r}")
    pixels = np.empty((n1, n2, 4), np.uint8)
    for j in range(n1):
        pixels[j], pos = _rle_scanline(data, pos, n2, path)
    value = np.empty((n1, n2, 3), np.float32)
    rows = max(1, _DECODE_BLOCK // max(1, 3 * n2))
    for j in range(0, n1, rows):  # a block of scanlines at a time: no float64 copy of the picture
        block = pixels[j:j + rows]
        mant = block[..., :3].astype(np.float64)
        e = block[..., 3].astype(np.int64)
        v = np.where(e[..., None] > 0, (mant + 0.5) * np.ldexp(1.0, e - 136)[..., None], 0.0)
        v = v / exposure / colorcorr
        value[j:j + rows] = v @ _XYZ_TO_LINEAR_SRGB.T if fmt == "32-bit_rle_xyze" else v
    # Orientation: Radiance's Y points up, so '-Y' is the usual top-to-bottom; '+X' left-to-right.
    if a1 == b"X":  # scanlines are columns: transpose to rows
        value = value.transpose(1, 0, 2)
        ysign, xsign = s2, s1
    else:
        ysign, xsign = s1, s2
    if ysign == b"+":
        value = value[::-1]
    if xsign == b"-":
        value = value[:, ::-1]
    return Image(rgb=np.ascontiguousarray(value, dtype=np.float32), variance=None, encoding="linear", bits=32,
                 dtype="rgbe", format="hdr", has_alpha=False, channels=("R", "G", "B"))


# --- Anything Pillow reads ------------------------------------------------------------------

def _read_pillow(data, path, check_size, fmt):
    from PIL import Image as PILImage, UnidentifiedImageError

    try:
        im = PILImage.open(io.BytesIO(data), formats=[fmt])  # that format's plugin, and no other
    except UnidentifiedImageError:
        raise ImageError(f"{path}: not a readable {fmt} file") from None
    with im:
        check_size(im.size)  # from the header: before a pixel is decoded
        im.load()
        fmt = (im.format or "unknown").lower()
        if im.mode in ("F", "I"):
            a = np.asarray(im, np.float64)
            if im.mode == "F":
                return Image(rgb=_grey_to_rgb(a).astype(np.float32), variance=None, encoding="linear", bits=32,
                             dtype="float32", format=fmt, has_alpha=False, channels=("Y",))
            top, bits = (65535 if a.max(initial=0) > 255 else 255), 16
            colour, alpha = _grey_to_rgb(_code_values_to_float(a[..., None], top, "srgb")[..., 0]), None
        else:
            has_alpha = "A" in im.getbands() or "transparency" in im.info
            code = np.asarray(im.convert("RGBA" if has_alpha else "RGB"))
            colour = _code_values_to_float(code[..., :3], 255, "srgb")
            alpha, bits = ((code[..., 3] / 255).astype(np.float32) if has_alpha else None), 8
        names = tuple(im.getbands())
    return Image(rgb=colour, variance=None, encoding="srgb", bits=bits,
                 dtype=f"uint{bits}", format=fmt, has_alpha=alpha is not None, channels=names, alpha=alpha)


_READERS = {"exr": _read_exr, "png": _read_png, "pfm": _read_pfm, "ppm": _read_pnm, "hdr": _read_hdr}
