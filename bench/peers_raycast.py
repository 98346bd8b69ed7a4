"""Ray-casting peers (run by bench/run): the rays `cargo bench --bench raycast` cast (the VHF
phantom's skin, the primary rays of the default rig's 8 stacks) cast again on the same mesh by
Open3D 0.20's RaycastingScene (Embree 3 inside, `cast_rays`) and by trimesh with Embree
(embreex, `intersects_location`, first hit), 2 threads, median of BENCH_REPS runs. Each
peer's hits are compared with ours: the share of rays where hit or miss agrees, and the
largest and the 99th-percentile difference of the distance where both hit. Prints one
JSON object per line.

Usage: peers_raycast.py DIR (the bench's output folder)
"""
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")
import numpy as np

d = Path(sys.argv[1])
reps = max(1, int(os.environ.get("BENCH_REPS", "3")))
v = np.fromfile(d / "vertices.f32", dtype="<f4").reshape(-1, 3)
t = np.fromfile(d / "triangles.u32", dtype="<u4").reshape(-1, 3)
rays = np.fromfile(d / "rays.f32", dtype="<f4").reshape(-1, 6)
ours = np.fromfile(d / "hits.f32", dtype="<f4")


def median_time(f):
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2], out


def report(name, build_s, cast_s, hit):
    hit = np.asarray(hit, dtype=np.float64)
    a, b = np.isfinite(hit), np.isfinite(ours)
    both = a & b
    diff = np.abs(hit[both] - ours[both])
    print(json.dumps({
        "bench": "raycast",
        "impl": name,
        "threads": 2,
        "rays": int(len(rays)),
        "hits": int(a.sum()),
        "triangles": int(len(t)),
        "build_seconds": round(build_s, 3),
        "cast_seconds": round(cast_s, 3),
        "rays_per_second": round(len(rays) / cast_s),
        "agree": round(float((a == b).mean()), 6),
        "diff_p99_mm": round(float(np.percentile(diff, 99)), 5) if len(diff) else None,
        "diff_max_mm": round(float(diff.max()), 5) if len(diff) else None,
    }), flush=True)


import open3d as o3d
import open3d.core as o3c

t0 = time.perf_counter()
scene = o3d.t.geometry.RaycastingScene()
scene.add_triangles(o3c.Tensor(v), o3c.Tensor(t.astype(np.uint32)))
# Embree builds its BVH at the first query: a one-ray cast belongs to the build
scene.cast_rays(o3c.Tensor(rays[:1]))
build = time.perf_counter() - t0
rt = o3c.Tensor(rays)
cast, ans = median_time(lambda: scene.cast_rays(rt, nthreads=2))
report("open3d-0.20 RaycastingScene", build, cast, ans["t_hit"].numpy())

import trimesh

mesh = trimesh.Trimesh(vertices=v.astype(np.float64), faces=t.astype(np.int64), process=False)
o, dirs = rays[:, :3].astype(np.float64), rays[:, 3:].astype(np.float64)
t0 = time.perf_counter()
from trimesh.ray.ray_pyembree import RayMeshIntersector

rmi = RayMeshIntersector(mesh)
rmi.intersects_first(o[:1], dirs[:1])
build = time.perf_counter() - t0


def trimesh_cast():
    loc, idx, _ = rmi.intersects_location(o, dirs, multiple_hits=False)
    hit = np.full(len(rays), np.inf)
    hit[idx] = np.linalg.norm(loc - o[idx], axis=1)
    return hit


cast, hit = median_time(trimesh_cast)
report("trimesh-" + trimesh.__version__ + " embreex", build, cast, hit)
