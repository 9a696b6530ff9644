"""OBJ and PLY triangle meshes (host-side NumPy). Polygons are fan-triangulated."""

import struct
from pathlib import Path

import numpy as np


class MeshError(ValueError):
    pass


def load_mesh(path: Path):
    """(vertices (V, 3) float64, faces (F, 3) int64) of an OBJ or PLY file."""
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return _load_obj(path)
    if suffix == ".ply":
        return _load_ply(path)
    raise MeshError(f"unsupported mesh format {suffix!r} (use .obj or .ply)")


def _fan(polygon):
    return [(polygon[0], polygon[k], polygon[k + 1]) for k in range(1, len(polygon) - 1)]


def _load_obj(path):
    vertices, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            try:
                if parts[0] == "v":
                    vertices.append([float(x) for x in parts[1:4]])
                elif parts[0] == "f":
                    idx = []
                    for token in parts[1:]:
                        k = int(token.split("/")[0])
                        idx.append(k - 1 if k > 0 else len(vertices) + k)
                    if len(idx) < 3:
                        raise MeshError(f"line {lineno}: a face needs 3 vertices")
                    faces.extend(_fan(idx))
            except (ValueError, IndexError) as e:
                raise MeshError(f"line {lineno}: cannot read {line.strip()!r} ({e})") from None
    return _checked(np.asarray(vertices, np.float64).reshape(-1, 3), np.asarray(faces, np.int64).reshape(-1, 3))


_PLY_TYPES = {
    "char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h",
    "ushort": "H", "uint16": "H", "int": "i", "int32": "i", "uint": "I", "uint32": "I",
    "float": "f", "float32": "f", "double": "d", "float64": "d",
}


def _load_ply(path):
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshError("not a PLY file (no 'ply' magic or no end_header)")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data[data.index(b"\n", end) + 1:]
    fmt, elements = None, []
    for line in header:
        p = line.split()
        if not p:
            continue
        if p[0] == "format":
            fmt = p[1]
        elif p[0] == "element":
            elements.append((p[1], int(p[2]), []))
        elif p[0] == "property" and elements:
            elements[-1][2].append(p[1:])
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshError(f"unsupported PLY format {fmt!r}")
    vertices, faces = [], []
    if fmt == "ascii":
        tokens = body.decode("ascii", errors="replace").split()
        pos = 0
        for name, count, props in elements:
            for _ in range(count):
                row = {}
                for prop in props:
                    if prop[0] == "list":
                        n = int(float(tokens[pos])); pos += 1
                        row[prop[-1]] = [int(float(t)) for t in tokens[pos:pos + n]]; pos += n
                    else:
                        row[prop[-1]] = float(tokens[pos]); pos += 1
                _ply_row(name, row, vertices, faces)
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        pos = 0
        for name, count, props in elements:
            for _ in range(count):
                row = {}
                for prop in props:
                    if prop[0] == "list":
                        cnt_fmt, item_fmt = _PLY_TYPES[prop[1]], _PLY_TYPES[prop[2]]
                        (n,) = struct.unpack_from(order + cnt_fmt, body, pos); pos += struct.calcsize(cnt_fmt)
                        row[prop[-1]] = list(struct.unpack_from(order + item_fmt * n, body, pos))
                        pos += struct.calcsize(item_fmt) * n
                    else:
                        f = _PLY_TYPES[prop[0]]
                        (row[prop[-1]],) = struct.unpack_from(order + f, body, pos); pos += struct.calcsize(f)
                _ply_row(name, row, vertices, faces)
    return _checked(np.asarray(vertices, np.float64).reshape(-1, 3), np.asarray(faces, np.int64).reshape(-1, 3))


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
