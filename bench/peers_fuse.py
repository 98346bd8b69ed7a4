"""Fusion peer (run by bench/run): Open3D 0.20's TSDF VoxelBlockGrid on the same eight
range images as `cargo bench --bench fuse` (its pinhole depth maps, intrinsics and
extrinsics), at the same voxel sizes, 2 threads. Scores both Open3D's surface points and
ours against the true skin with the same code: accuracy = mean distance from each point to
the true surface (Open3D RaycastingScene, exact point-to-triangle), completeness = mean
distance from each true-skin vertex above the floor that some view saw to the nearest
point, Chamfer = their mean. Prints one JSON object per line.

Usage: peers_fuse.py DIR (the bench's output folder) [RANGEBODY_JSONL]
"""
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")
import numpy as np
import open3d as o3d
import open3d.core as o3c

d = Path(sys.argv[1])
meta = json.load(open(d / "views.json"))
ours = {}
if len(sys.argv) > 2:
    for line in open(sys.argv[2]):
        if line.strip():
            r = json.loads(line)
            if r.get("bench") == "fuse":
                ours[float(r["voxel"])] = r
reps = max(1, int(os.environ.get("BENCH_REPS", "3")))

truth = o3d.t.io.read_triangle_mesh(str(d / "truth_skin.ply"))
scene = o3d.t.geometry.RaycastingScene()
scene.add_triangles(truth)
tv = truth.vertex.positions.numpy()

views = []
for v in meta["views"]:
    depth = np.fromfile(d / v["depth"], dtype="<f4").reshape(v["height"], v["width"])
    views.append((
        o3d.t.geometry.Image(o3c.Tensor(depth)),
        o3c.Tensor(np.array(v["intrinsic"], dtype=np.float64)),
        o3c.Tensor(np.array(v["extrinsic"], dtype=np.float64)),
        depth,
        np.array(v["intrinsic"]),
        np.array(v["extrinsic"]),
    ))

# the true-skin vertices some view saw (projects into a view within 2 mm of its depth)
floor = meta.get("floor") or 0.0
seen = np.zeros(len(tv), bool)
for _, _, _, depth, K, E in views:
    q = tv @ E[:3, :3].T + E[:3, 3]
    z = q[:, 2]
    ok = z > 0
    u = np.full(len(tv), -1)
    w = np.full(len(tv), -1)
    u[ok] = np.round(K[0, 0] * q[ok, 0] / z[ok] + K[0, 1] * q[ok, 1] / z[ok] + K[0, 2]).astype(int)
    w[ok] = np.round(K[1, 1] * q[ok, 1] / z[ok] + K[1, 2]).astype(int)
    h, wd = depth.shape
    inb = ok & (u >= 0) & (w >= 0) & (u < wd) & (w < h)
    dd = np.zeros(len(tv))
    dd[inb] = depth[w[inb], u[inb]]
    seen |= inb & (dd > 0) & (np.abs(dd - z) < 2.0)
seen &= tv[:, 2] > floor + 3.0
ref = o3d.core.Tensor(tv[seen].astype(np.float32))


def score(points):
    p = o3c.Tensor(points.astype(np.float32))
    acc = scene.compute_distance(p).numpy()
    nn = o3d.core.nns.NearestNeighborSearch(p)
    nn.knn_index()
    _, d2 = nn.knn_search(ref, 1)
    comp = np.sqrt(d2.numpy()[:, 0])
    return {
        "accuracy_mean_mm": round(float(acc.mean()), 4),
        "accuracy_median_mm": round(float(np.median(acc)), 4),
        "completeness_mean_mm": round(float(comp.mean()), 4),
        "chamfer_mm": round(float(0.5 * (acc.mean() + comp.mean())), 4),
    }


for voxel in (2.0, 1.0):
    times, extract = [], []
    for _ in range(reps):
        vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight"),
            attr_dtypes=(o3c.float32, o3c.float32),
            attr_channels=((1), (1)),
            voxel_size=voxel,
            block_resolution=16,
            block_count=200000,
            device=o3c.Device("CPU:0"),
        )
        per = []
        for img, K, E, *_ in views:
            t = time.perf_counter()
            blocks = vbg.compute_unique_block_coordinates(img, K, E, depth_scale=1.0, depth_max=3000.0, trunc_voxel_multiplier=4.0)
            vbg.hashmap().activate(blocks)
            vbg.integrate(blocks, img, K, E, depth_scale=1.0, depth_max=3000.0, trunc_voxel_multiplier=4.0)
            per.append(time.perf_counter() - t)
        times.append(sum(per))
        t = time.perf_counter()
        pcd = vbg.extract_point_cloud(weight_threshold=0.5)
        extract.append(time.perf_counter() - t)
    pts = pcd.point.positions.numpy()
    pts = pts[pts[:, 2] > floor + 0.5]
    s = float(np.median(times))
    row = {"bench": "fuse", "impl": "open3d-0.20-vbg", "threads": 2, "voxel": voxel, "views": len(views),
           "seconds": round(s, 3), "ms_per_image": round(1000 * s / len(views), 1),
           "extract_seconds": round(float(np.median(extract)), 3), "points": int(len(pts)),
           "truth_vertices_seen": int(seen.sum())}
    row.update(score(pts))
    print(json.dumps(row))
    if voxel in ours:
        r = dict(ours[voxel])
        ply = o3d.t.io.read_point_cloud(str(d / r["points_file"])).point.positions.numpy()
        r.update(score(ply))
        r["impl"] = "rangebody-scored"
        print(json.dumps(r))
