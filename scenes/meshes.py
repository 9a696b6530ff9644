"""OBJ and PLY triangle meshes (host-side NumPy). Polygons are fan-triangulated.

A broken file is a MeshError, never a crash or a huge allocation: only a regular file is read
(a FIFO or a device is refused unread), a PLY header's counts are checked against the file's size
and against `max_triangles` (the caller's memory budget) before anything else is read, an OBJ
stops at `max_triangles`, and a face's list count is checked against what is left of the file.
"""

import os
import stat
import struct
from pathlib import Path

import numpy as np


class MeshError(ValueError):
    """A mesh file that cannot be used (the loader adds the scene file and the field)."""


MAX_MESH_BYTES = 2 << 30  # a mesh file: 10⁷ binary PLY triangles take about 300 MB


def load_mesh(path: Path, max_triangles=None):
    """(vertices (V, 3) float64, faces (F, 3) int64) of an OBJ or PLY file; MeshError when it holds
    (a PLY: when its header claims) more than `max_triangles` triangles."""
    suffix = path.suffix.lower()
    if suffix not in (".obj", ".ply"):
        raise MeshError(f"unsupported mesh format {suffix!r} (use .obj or .ply)")
    data = read_regular_file(path, MAX_MESH_BYTES, "mesh file", MeshError)
    if suffix == ".obj":
        return _load_obj(data, max_triangles)
    return _load_ply(data, max_triangles)


def _too_many(claim, max_triangles):
    return MeshError(f"{claim}, more than the {max_triangles} triangles the memory budget allows "
                     f"(render --memory-budget GIB raises it)")


def read_regular_file(path, limit, what, error):
    """The bytes of a regular file of at most `limit` bytes, else `error(message)` raised: stat
    before open (a FIFO would block the open itself), open non-blocking, fstat the descriptor,
    read no more than `limit` + 1 bytes. The loader reads scene files with it too."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise error("no such file") from None
    except OSError as e:
        raise error(f"cannot read ({e.strerror or e})") from None
    if not stat.S_ISREG(mode):
        raise error(f"is {_file_kind(mode)}, not a regular {what}: refused unread")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise error(f"cannot read ({e.strerror})") from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"is {_file_kind(st.st_mode)}, not a regular {what}: refused unread")
        if st.st_size > limit:
            raise error(f"{st.st_size} bytes, more than the {limit >> 20} MiB a {what} may have")
        raw = f.read(limit + 1)
    if len(raw) > limit:
        raise error(f"more than the {limit >> 20} MiB a {what} may have")
    return raw


def _file_kind(mode):
    return ("a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else
            "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode)
            else "not a file")


def _fan(polygon):
    return [(polygon[0], polygon[k], polygon[k + 1]) for k in range(1, len(polygon) - 1)]


def _load_obj(data, max_triangles=None):
    import io

    vertices, faces = [], []
    with io.StringIO(data.decode("utf-8", errors="replace")) as f:
        for lineno, line in enumerate(f, 1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            try:
                if parts[0] == "v":
                    if len(parts) < 4:
                        raise MeshError(f"line {lineno}: a vertex needs x, y and z: {line.strip()!r}")
                    vertices.append([float(x) for x in parts[1:4]])
                elif parts[0] == "f":
                    idx = []
                    for token in parts[1:]:
                        k = int(token.split("/")[0])
                        if abs(k) > 2 ** 31:
                            raise MeshError(f"line {lineno}: vertex index {k} is out of range")
                        idx.append(k - 1 if k > 0 else len(vertices) + k)
                    if len(idx) < 3:
                        raise MeshError(f"line {lineno}: a face needs 3 vertices")
                    faces.extend(_fan(idx))
                    if max_triangles is not None and len(faces) > max_triangles:
                        raise _too_many(f"{len(faces)} triangles by line {lineno}", max_triangles)
            except (ValueError, IndexError) as e:
                if isinstance(e, MeshError):
                    raise
                raise MeshError(f"line {lineno}: cannot read {line.strip()!r} ({e})") from None
    return _checked(np.asarray(vertices, np.float64).reshape(-1, 3), np.asarray(faces, np.int64).reshape(-1, 3))


_PLY_TYPES = {
    "char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h",
    "ushort": "H", "uint16": "H", "int": "i", "int32": "i", "uint": "I", "uint32": "I",
    "float": "f", "float32": "f", "double": "d", "float64": "d",
}
MAX_POLYGON = 1 << 16  # vertices of one face: a PLY list count above this is a broken file


def _ply_type(name):
    if name not in _PLY_TYPES:
        raise MeshError(f"unknown PLY property type {name!r} (known: {', '.join(_PLY_TYPES)})")
    return _PLY_TYPES[name]


def _ply_header(data):
    """(format, [(element, count, [property, ...])], body) of a PLY file, its counts checked
    against the file's size before anything is allocated."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshError("not a PLY file (no 'ply' magic or no end_header)")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    newline = data.find(b"\n", end)
    body = data[newline + 1:] if newline >= 0 else b""
    fmt, elements = None, []
    for lineno, line in enumerate(header, 1):
        p = line.split()
        if not p:
            continue
        if p[0] == "format":
            fmt = p[1] if len(p) > 1 else None
        elif p[0] == "element":
            if len(p) < 3 or not p[2].isdigit():
                raise MeshError(f"header line {lineno}: {line.strip()!r}: an element needs a name and a count")
            elements.append((p[1], int(p[2]), []))
        elif p[0] == "property" and elements:
            if len(p) < 3 or (p[1] == "list" and len(p) < 5):
                raise MeshError(f"header line {lineno}: {line.strip()!r}: a property needs a type and a name")
            for t in (p[2:4] if p[1] == "list" else p[1:2]):
                _ply_type(t)
            elements[-1][2].append(p[1:])
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshError(f"unsupported PLY format {fmt!r}")
    for name, count, props in elements:
        if name == "vertex":
            missing = [a for a in "xyz" if a not in [q[-1] for q in props]]
            if missing:
                raise MeshError(f"element vertex has no property {', '.join(map(repr, missing))}")
    # the least each element can occupy: binary, the bytes of its scalars and list counts; ASCII,
    # one character and a separator per value
    least = 0
    for name, count, props in elements:
        if fmt == "ascii":
            per_row = 2 * len(props)
        else:
            per_row = sum(struct.calcsize(_ply_type(q[1] if q[0] == "list" else q[0])) for q in props)
        least += count * per_row
    if least > len(body) + 1:
        claims = ", ".join(f"{count} {name}" for name, count, _ in elements)
        raise MeshError(f"the header claims {claims}, more than the file's {len(body)} bytes of data can hold")
    return fmt, elements, body


def _load_ply(data, max_triangles=None):
    fmt, elements, body = _ply_header(data)
    claimed = sum(count for name, count, _ in elements if name == "face")  # each face ≥ 1 triangle
    if max_triangles is not None and claimed > max_triangles:
        raise _too_many(f"the header claims {claimed} faces", max_triangles)
    vertices, faces = [], []
    try:
        if fmt == "ascii":
            _ply_ascii(body, elements, vertices, faces)
        else:
            _ply_binary(body, elements, "<" if fmt == "binary_little_endian" else ">", vertices, faces)
    except (IndexError, struct.error):
        raise MeshError("the data ends before the elements the header declares") from None
    except ValueError as e:
        if isinstance(e, MeshError):
            raise
        raise MeshError(f"cannot read a value ({e})") from None
    return _checked(np.asarray(vertices, np.float64).reshape(-1, 3), np.asarray(faces, np.int64).reshape(-1, 3))


def _list_count(n, room):
    if not 0 <= n <= min(MAX_POLYGON, room):
        raise MeshError(f"a list count of {n}: more than the {max(room, 0)} values left in the file "
                        f"(and at most {MAX_POLYGON} per face)")
    return n


def _ply_ascii(body, elements, vertices, faces):
    tokens = body.decode("ascii", errors="replace").split()
    pos = 0
    for name, count, props in elements:
        for _ in range(count):
            row = {}
            for prop in props:
                if prop[0] == "list":
                    n = _list_count(int(float(tokens[pos])), len(tokens) - pos - 1); pos += 1
                    row[prop[-1]] = [int(float(t)) for t in tokens[pos:pos + n]]; pos += n
                else:
                    row[prop[-1]] = float(tokens[pos]); pos += 1
            _ply_row(name, row, vertices, faces)


def _ply_binary(body, elements, order, vertices, faces):
    pos = 0
    for name, count, props in elements:
        for _ in range(count):
            row = {}
            for prop in props:
                if prop[0] == "list":
                    cnt_fmt, item_fmt = _PLY_TYPES[prop[1]], _PLY_TYPES[prop[2]]
                    (n,) = struct.unpack_from(order + cnt_fmt, body, pos); pos += struct.calcsize(cnt_fmt)
                    n = _list_count(int(n), (len(body) - pos) // struct.calcsize(item_fmt))
                    row[prop[-1]] = list(struct.unpack_from(f"{order}{n}{item_fmt}", body, pos))
                    pos += struct.calcsize(item_fmt) * n
                else:
                    f = _PLY_TYPES[prop[0]]
                    (row[prop[-1]],) = struct.unpack_from(order + f, body, pos); pos += struct.calcsize(f)
            _ply_row(name, row, vertices, faces)


def _ply_row(name, row, vertices, faces):
    if name == "vertex":
        vertices.append([row["x"], row["y"], row["z"]])
    elif name == "face":
        idx = row.get("vertex_indices", row.get("vertex_index"))
        if idx is None or len(idx) < 3:
            raise MeshError("a face needs a vertex_indices list of 3 or more")
        faces.extend(_fan(idx))


def _checked(vertices, faces):
    if len(faces) == 0:
        raise MeshError("the mesh has no faces")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError("a face refers to a vertex that does not exist")
    if not np.all(np.isfinite(vertices)):
        raise MeshError("a vertex coordinate is not finite")
    return vertices, faces
