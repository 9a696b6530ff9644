"""A renderer's mesh path behind the JSON-lines protocol of docs/student_functions.md §Protocol: `intersect_mesh` only.

    python exec_mesh.py correct|leaky
"""

import importlib.util
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("mesh", os.path.join(HERE, f"mesh_{sys.argv[1]}.py"))
mesh = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mesh)

for line in sys.stdin:
    request = json.loads(line)
    if request["fn"] != "intersect_mesh":
        print(json.dumps({"id": request["id"], "error": "unknown function"}), flush=True)
        continue
    o, d, vertices, faces = request["args"]
    hit = mesh.intersect_mesh(np.array(o, float), np.array(d, float), np.array(vertices, float),
                              np.array(faces, np.int64))
    print(json.dumps({"id": request["id"], "result": None if hit is None else [float(x) for x in hit]}), flush=True)
