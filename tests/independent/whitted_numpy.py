"""An independent Whitted ray tracer in plain NumPy float64, written from the contract alone.

It shares no code with `reference/`: it reads the scene JSON itself, builds its own camera
(docs/conventions.md §Camera), intersects with its own ray–sphere quadratic and Möller–Trumbore ray–triangle test,
and recurses per ray in Python (docs/methods.md §whitted):

    value(node) = local + kr ⊙ value(reflected) + kt ⊙ value(transmitted)
    local = ka·Ia + Σ_visible lights I_l·(kd·max(0, N·L) + ks·max(0, N·H)^ns),  H = normalize(L − O)

Only the spectral-to-RGB conversion is borrowed (`gi_oracle.scenes.spectra`), since colour
matching is not what this cross-check is about. Slow by design: one ray at a time.

Choices where the contract is silent (a pbrt / course reader's expectations):
- missing coefficients are 0; `ns` defaults to 1, `ior` to 1, a light's `falloff` to inverse_square;
- a material with `albedo` and neither `ka` nor `kd` has ka = kd = albedo;
- a ray that hits the front of an emitter takes its emission and nothing else (no shading, no
  children); the back of an emitter is shaded like any surface;
- ε = 1e-4 × the diagonal of the bounding box of the shapes (not the camera or the lights);
- the shadow ray leaves p + ε·N towards the light and is blocked by any hit closer than
  (distance from its origin to the light) − ε; I_l / d² uses the distance from p.
"""

import collections
import json
import math
from pathlib import Path

import numpy as np


def _colour(value, kind):
    if isinstance(value, dict):
        from gi_oracle.scenes import spectra

        convert = spectra.radiance_to_rgb if kind == "radiance" else spectra.reflectance_to_rgb
        return np.asarray(convert(value["wavelengths"], value["values"]), np.float64)
    if isinstance(value, (int, float)):
        return np.full(3, float(value))
    return np.asarray(value, np.float64)


def _unit(v):
    return v / np.linalg.norm(v)


class Material:
    def __init__(self, m):
        def col(key, kind="reflectance"):
            return _colour(m[key], kind) if key in m else np.zeros(3)

        if "albedo" in m and "ka" not in m and "kd" not in m:
            self.ka = self.kd = col("albedo")
        else:
            self.ka, self.kd = col("ka"), col("kd")
        self.ks, self.kr, self.kt = col("ks"), col("kr"), col("kt")
        self.ns = float(m.get("ns", 1.0))
        self.ior = float(m.get("ior", 1.0))
        self.emission = col("emission", "radiance")


class Scene:
    """The scene file as plain arrays: triangles (T, 3, 3), spheres, materials, lights, camera."""

    def __init__(self, data, width=None, height=None):
        cam = data["camera"]
        self.width = int(width or cam["width"])
        self.height = int(height or cam["height"])
        names = list(data["materials"])
        self.materials = [Material(data["materials"][n]) for n in names]
        index = {n: k for k, n in enumerate(names)}
        tris, tri_mat, centers, radii, sph_mat = [], [], [], [], []
        for shape in data["shapes"]:
            mat = index[shape["material"]]
            if shape["type"] == "sphere":
                centers.append(shape["center"])
                radii.append(float(shape["radius"]))
                sph_mat.append(mat)
            elif shape["type"] == "triangle":
                tris.append(shape["vertices"])
                tri_mat.append(mat)
            elif shape["type"] == "quad":
                v = shape["vertices"]
                tris += [[v[0], v[1], v[2]], [v[0], v[2], v[3]]]
                tri_mat += [mat, mat]
            else:
                raise NotImplementedError(f"shape type {shape['type']!r}")
        self.tris = np.asarray(tris, np.float64).reshape(-1, 3, 3)
        self.tri_mat = np.asarray(tri_mat, int)
        self.e1 = self.tris[:, 1] - self.tris[:, 0]
        self.e2 = self.tris[:, 2] - self.tris[:, 0]
        n = np.cross(self.e1, self.e2)
        self.tri_normal = n / np.linalg.norm(n, axis=1, keepdims=True).clip(1e-300)
        self.centers = np.asarray(centers, np.float64).reshape(-1, 3)
        self.radii = np.asarray(radii, np.float64)
        self.sph_mat = np.asarray(sph_mat, int)

        points = [self.tris.reshape(-1, 3), self.centers - self.radii[:, None], self.centers + self.radii[:, None]]
        points = np.concatenate(points)
        self.eps = 1e-4 * float(np.linalg.norm(points.max(0) - points.min(0)))

        self.lights = [(np.asarray(l["position"], np.float64), _colour(l["intensity"], "radiance"),
                        l.get("falloff", "inverse_square") == "inverse_square")
                       for l in data.get("lights", [])]
        self.background = _colour(data.get("background", [0, 0, 0]), "radiance")
        self.ambient = _colour(data.get("ambient", [0, 0, 0]), "radiance")
        self.max_depth = int(data.get("max_depth", 5))
        self.events = collections.Counter()  # what the traced rays met: 'tir', 'blocked', 'emitter' ...

        # camera, docs/conventions.md §Camera
        self.eye = np.asarray(cam["position"], np.float64)
        f = np.asarray(cam["look_at"], np.float64) - self.eye if "look_at" in cam else np.asarray(cam["direction"], np.float64)
        self.forward = _unit(f)
        self.right = _unit(np.cross(self.forward, np.asarray(cam["up"], np.float64)))
        self.up = np.cross(self.right, self.forward)
        if "fov_y_deg" in cam:
            self.tan_y = math.tan(math.radians(cam["fov_y_deg"]) / 2)
        else:
            film = cam["film_size"]
            film_h = float(film[1]) if isinstance(film, (list, tuple)) else float(film)
            self.tan_y = film_h / 2 / float(cam["focal_length"])
        self.tan_x = self.width / self.height * self.tan_y

    # -- rays ---------------------------------------------------------------------------------
    def primary_ray(self, i, j):
        x = (2 * (i + 0.5) / self.width - 1) * self.tan_x
        y = (1 - 2 * (j + 0.5) / self.height) * self.tan_y
        return self.eye.copy(), _unit(self.forward + x * self.right + y * self.up)

    def intersect(self, o, d):
        self.events["rays"] += 1
        """Closest hit with t > 0: (t, point, unit outward normal, material) or None."""
        best_t, best = np.inf, None
        if len(self.tris):
            # Möller–Trumbore, both sides
            p = np.cross(d, self.e2)
            det = np.einsum("ij,ij->i", self.e1, p)
            ok = np.abs(det) > 1e-300
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            s = o - self.tris[:, 0]
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, self.e1)
            v = (q @ d) * inv
            t = np.einsum("ij,ij->i", self.e2, q) * inv
            hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
            if hit.any():
                k = int(np.argmin(np.where(hit, t, np.inf)))
                best_t = t[k]
                best = ("tri", k)
        if len(self.radii):
            delta = self.centers - o
            b = delta @ d
            disc = b * b - np.einsum("ij,ij->i", delta, delta) + self.radii ** 2
            root = np.sqrt(np.maximum(disc, 0.0))
            t0, t1 = b - root, b + root
            t = np.where(t0 > 0, t0, t1)
            hit = (disc >= 0) & (t > 0)
            if hit.any():
                k = int(np.argmin(np.where(hit, t, np.inf)))
                if t[k] < best_t:
                    best_t = t[k]
                    best = ("sph", k)
        if best is None:
            return None
        point = o + best_t * d
        if best[0] == "tri":
            return best_t, point, self.tri_normal[best[1]], self.tri_mat[best[1]]
        k = best[1]
        return best_t, point, (point - self.centers[k]) / self.radii[k], self.sph_mat[k]

    def blocked(self, o, d, distance):
        h = self.intersect(o, d)
        return h is not None and h[0] < distance - self.eps

    # -- the ray tree -------------------------------------------------------------------------
    def trace(self, o, d, level=1):
        h = self.intersect(o, d)
        if h is None:
            return self.background.copy()
        _, p, n, mat_index = h
        m = self.materials[mat_index]
        front = float(np.dot(d, n)) < 0
        if front and np.any(m.emission > 0):
            self.events["emitter"] += 1
            return m.emission.copy()
        N = n if front else -n  # faces the incoming ray
        value = m.ka * self.ambient
        for pos, intensity, inverse_square in self.lights:
            to_light = pos - p
            dist = float(np.linalg.norm(to_light))
            L = to_light / dist
            n_dot_l = float(np.dot(N, L))
            if n_dot_l <= 0:
                continue
            so = p + self.eps * N
            sd = pos - so
            sdist = float(np.linalg.norm(sd))
            if self.blocked(so, sd / sdist, sdist):
                self.events["blocked"] += 1
                continue
            I = intensity / dist ** 2 if inverse_square else intensity
            H = _unit(L - d)
            spec = max(0.0, float(np.dot(N, H))) ** m.ns
            value = value + I * (m.kd * n_dot_l + m.ks * spec)
        if level < self.max_depth:
            if np.any(m.kr > 0):
                r = d - 2 * np.dot(d, N) * N
                value = value + m.kr * self.trace(p + self.eps * N, _unit(r), level + 1)
            if np.any(m.kt > 0):
                n1, n2 = (1.0, m.ior) if front else (m.ior, 1.0)
                eta = n1 / n2
                cos_i = -float(np.dot(d, N))
                k = 1 - eta * eta * (1 - cos_i * cos_i)
                if k >= 0:  # else total internal reflection: no transmitted branch
                    t = eta * d - (math.sqrt(k) - eta * cos_i) * N
                    self.events["entering" if front else "leaving"] += 1
                    value = value + m.kt * self.trace(p - self.eps * N, _unit(t), level + 1)
                else:
                    self.events["tir"] += 1
        return value

    def pixel(self, i, j):
        return self.trace(*self.primary_ray(i, j))

    def render(self):
        img = np.zeros((self.height, self.width, 3))
        for j in range(self.height):
            for i in range(self.width):
                img[j, i] = self.pixel(i, j)
        return img


def load(scene, width=None, height=None):
    """A `Scene` from a dict, a path, or the name of a bundled scene."""
    if isinstance(scene, dict):
        return Scene(scene, width, height)
    path = Path(scene)
    if not path.exists():
        path = Path(__file__).resolve().parents[2] / "scenes" / f"{scene}.json"
    return Scene(json.loads(path.read_text()), width, height)


def render(scene, width=None, height=None):
    """(H, W, 3) float64 linear radiance, one sample at each pixel centre."""
    return load(scene, width, height).render()
