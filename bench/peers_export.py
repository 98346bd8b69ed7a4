"""Mesh export peers (run by bench/run after `cargo bench --bench export`): the same true skin
read from the same archive with h5py, written by meshio (binary PLY, OBJ, binary STL, VTU) and
trimesh (binary PLY, OBJ, binary STL); median of BENCH_REPS runs. Each file is read back by its
own library to check the counts. Prints one JSON object per line.

Usage: python bench/peers_export.py ARCHIVE OUT_DIR
"""
import json
import os
import sys
import time
import warnings
from pathlib import Path

import h5py
import meshio
import numpy as np
import trimesh

archive, out = Path(sys.argv[1]), Path(sys.argv[2])
out.mkdir(parents=True, exist_ok=True)
warnings.filterwarnings("ignore", category=RuntimeWarning)  # meshio's STL normals of slivers
reps = max(1, int(os.environ.get("BENCH_REPS", "5")))
with h5py.File(archive, "r") as f:
    v = f["truth/skin/vertices"][()]
    t = f["truth/skin/triangles"][()].astype(np.int64)


def timed(name, fmt, write, check):
    path = out / f"{name}.{fmt}"
    times = []
    for _ in range(reps):
        if path.exists():
            path.unlink()
        t0 = time.perf_counter()
        write(path)
        times.append(time.perf_counter() - t0)
    nv, nt = check(path)
    # STL stores each triangle's corners; readers merge equal ones (a few vertices of the
    # skin share a position), so only its triangles are counted
    assert nt == len(t) and (fmt == "stl" or nv == len(v)), (name, fmt, nv, nt)
    times.sort()
    print(json.dumps({"bench": "export", "impl": name, "format": fmt, "vertices": len(v),
                      "triangles": len(t), "seconds": round(times[len(times) // 2], 4),
                      "bytes": path.stat().st_size}))


m = meshio.Mesh(v, [("triangle", t.astype(np.int32))])
for fmt, kw in [("ply", {"binary": True}), ("obj", {}), ("stl", {"binary": True}), ("vtu", {"binary": True, "compression": None})]:
    def check(p):
        r = meshio.read(p)
        return len(r.points), sum(len(c.data) for c in r.cells)
    timed(f"meshio-{meshio.__version__}", fmt, lambda p, fmt=fmt, kw=kw: meshio.write(p, m, file_format={"ply": "ply", "obj": "obj", "stl": "stl", "vtu": "vtu"}[fmt], **kw), check)

tm = trimesh.Trimesh(vertices=v, faces=t, process=False)
for fmt in ["ply", "obj", "stl"]:
    def check(p, fmt=fmt):
        r = trimesh.load(p, process=False, force="mesh")
        return len(r.vertices), len(r.faces)
    timed(f"trimesh-{trimesh.__version__}", fmt, lambda p, fmt=fmt: tm.export(p, file_type=fmt), check)
