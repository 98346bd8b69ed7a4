"""Real clients open rangebody's files: h5py reads the archive and finds what the schema
documents; pyvista (VTK) reads every export; meshio reads .ply, .vtk and .vtu.

Usage: python tests/python/check_clients.py DEMO_DIR   (after `cargo run --release -- demo`)
Prints one line per check and a closing 'N passed, N failed'.
"""
import json
import re
import sys
import traceback
from pathlib import Path

import h5py
import meshio
import numpy as np
import pyvista as pv

ROOT = Path(__file__).resolve().parents[2]
demo = Path(sys.argv[1] if len(sys.argv) > 1 else ROOT / "demo")
archive = demo / "chessboard.h5"
schema = json.loads((ROOT / "schema" / "rangebody.schema.json").read_text())

passed, failed = 0, 0


def check(name, fn):
    global passed, failed
    try:
        fn()
        print(f"ok   {name}")
        passed += 1
    except Exception:
        print(f"FAIL {name}")
        traceback.print_exc()
        failed += 1


def as_str(v):
    return v.decode() if isinstance(v, bytes) else str(v)


def dtype_name(dt):
    return {"u1": "uint8", "u2": "uint16", "u4": "uint32", "u8": "uint64", "i1": "int8", "i2": "int16",
            "i4": "int32", "i8": "int64", "f4": "float32", "f8": "float64"}[dt.str[1:]]


def groups_matching(f, pattern):
    parts = pattern.split("/")
    found = [("", {})]
    for p in parts:
        nxt = []
        for path, b in found:
            g = f[path] if path else f
            if p.startswith("{"):
                for k in g.keys():
                    if isinstance(g[k], h5py.Group):
                        nxt.append((f"{path}/{k}".strip("/"), {**b, p[1:-1]: k}))
            elif p in g:
                nxt.append((f"{path}/{p}".strip("/"), b))
        found = nxt
    return found


def h5py_archive():
    with h5py.File(archive, "r") as f:
        for a in schema["root"]["attributes"]:
            assert a["name"] in f.attrs, a["name"]
            if "value" in a:
                assert as_str(f.attrs[a["name"]]) == a["value"]
        assert re.match(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(Z|[+-]\d\d:\d\d)$", as_str(f.attrs["created"]))
        seen = 0
        for g in schema["groups"]:
            for path, _ in groups_matching(f, g["path"]):
                seen += 1
                grp = f[path]
                assert as_str(grp.attrs["kind"]) == g["kind"], path
                for a in g["attributes"]:
                    if a.get("required", True):
                        assert a["name"] in grp.attrs, f"{path}@{a['name']}"
                    if a["type"] == "json" and a["name"] in grp.attrs:
                        json.loads(as_str(grp.attrs[a["name"]]))
                sym = {}
                for d in g["datasets"]:
                    if d["name"] not in grp:
                        assert not d.get("required", True), f"{path}/{d['name']} missing"
                        continue
                    ds = grp[d["name"]]
                    allowed = d["dtype"] if isinstance(d["dtype"], list) else [d["dtype"]]
                    assert dtype_name(ds.dtype) in allowed, (path, d["name"], ds.dtype)
                    assert len(ds.shape) == len(d["shape"]), (path, d["name"])
                    for want, have in zip(d["shape"], ds.shape):
                        if isinstance(want, int):
                            assert want == have, (path, d["name"], ds.shape)
                        else:
                            assert sym.setdefault(want, have) == have, (path, d["name"], want)
                    assert as_str(ds.attrs["units"]) == d["units"], (path, d["name"])
        assert seen >= 1 + 3 + 3 + 3 + 4, seen
        fr = f["captures/station0/pos0/frames"]
        assert fr.chunks == (1, 1024, 1280), fr.chunks
        assert fr.compression == "gzip" and fr.shuffle
        assert fr[5].shape == (1024, 1280) and fr.dtype == np.uint8
        from PIL import Image
        src = Path(as_str(f["captures/station0/pos0"].attrs["source"]))
        for i in (0, 5, 41):
            assert np.array_equal(fr[i], np.asarray(Image.open(src / f"graycode_{i:02d}.png"))), i
        rec = json.loads(as_str(f["provenance/decode"].attrs["records"]))
        assert rec["/decode/station0/pos0"]["inputs"]["/captures/station0/pos0/frames"].startswith("sha256:")


def valid_count(k):
    with h5py.File(archive, "r") as f:
        return int(f[f"range/station0/pos{k}/valid"][()].astype(bool).sum())


def pyvista_reads(k, ext):
    def run():
        n = valid_count(k)
        m = pv.read(demo / f"range_pos{k}.{ext}")
        if ext in ("vti", "vtkhdf"):
            assert m.n_points == 1280 * 1024, m.n_points
            assert tuple(m.dimensions) == (1280, 1024, 1), m.dimensions
            assert int(np.asarray(m.point_data["valid"]).sum()) == n
            pts = np.asarray(m.point_data["points"]).reshape(1024, 1280, 3)
            with h5py.File(archive, "r") as f:
                ref = f[f"range/station0/pos{k}/points"][()]
            assert np.array_equal(np.isnan(pts), np.isnan(ref))
            assert np.array_equal(np.nan_to_num(pts), np.nan_to_num(ref))
        else:
            assert m.n_points == n, (m.n_points, n)
            with h5py.File(archive, "r") as f:
                ref = f[f"range/station0/pos{k}/points"][()]
                v = f[f"range/station0/pos{k}/valid"][()].astype(bool)
            assert np.array_equal(np.asarray(m.points, dtype=np.float32), ref[v])
    return run


def meshio_reads(k, ext):
    def run():
        m = meshio.read(demo / f"range_pos{k}.{ext}")
        assert len(m.points) == valid_count(k), (len(m.points), valid_count(k))
    return run


check("h5py opens the archive and finds every documented dataset and attribute", h5py_archive)
for k in range(3):
    for ext in ("ply", "vtp", "vtk", "vtu", "vti", "vtkhdf"):
        check(f"pyvista reads range_pos{k}.{ext}", pyvista_reads(k, ext))
    for ext in ("ply", "vtk", "vtu"):
        check(f"meshio reads range_pos{k}.{ext}", meshio_reads(k, ext))

def capture_stacks():
    """The first capture as .vti and .vtkhdf image stacks (pyvista) and as a PNG folder (PIL):
    every frame equal to the archive's, rows upright in VTK's y-up frame."""
    with h5py.File(archive, "r") as f:
        ref = f["captures/station0/pos0/frames"][()]
    n, h, w = ref.shape
    for ext in ("vti", "vtkhdf"):
        m = pv.read(demo / f"capture_pos0.{ext}")
        assert tuple(m.dimensions) == (w, h, n), (ext, m.dimensions)
        v = np.asarray(m.point_data["intensity"])
        assert v.dtype == ref.dtype, (ext, v.dtype)
        assert np.array_equal(v.reshape(n, h, w)[:, ::-1, :], ref), ext
    from PIL import Image
    folder = demo / "capture_pos0_png"
    files = sorted(folder.glob("frame_*.png"))
    assert len(files) == n, len(files)
    for i in (0, 7, n - 1):
        assert np.array_equal(np.asarray(Image.open(files[i])), ref[i]), i
    layout = json.loads((folder / "layout.json").read_text())
    assert layout["frames"] == n


check("pyvista reads the capture as .vti and .vtkhdf stacks, PIL its PNG folder", capture_stacks)


def phantom_exports():
    with h5py.File(demo / "phantom.h5", "r") as f:
        nv = f["truth/skin/vertices"].shape[0]
        nt = f["truth/skin/triangles"].shape[0]
        assert "Andreassen" in as_str(f.attrs["attribution"])
        names = json.loads(as_str(f["truth/joints"].attrs["names"]))
        assert names == ["knee", "ankle", "mtp1", "mtp2", "mtp3", "mtp4", "mtp5"], names
        lm = json.loads(as_str(f["truth/landmarks"].attrs["names"]))
        assert lm == [f"toe{k}" for k in range(1, 6)], lm
        assert f["truth/landmarks/positions"].shape == (5, 3)
        nrange = int(f["range/front/pos0/valid"][()].astype(bool).sum())
    for ext in ("ply", "obj", "vtp"):
        m = pv.read(demo / f"phantom_skin.{ext}")
        assert m.n_points == nv and m.n_cells == nt, (ext, m.n_points, m.n_cells)
    m = meshio.read(demo / "phantom_skin.obj")
    assert len(m.points) == nv
    with h5py.File(demo / "phantom.h5", "r") as f:
        # calibrated stations, each with its stage positions (the two measured + cal0)
        npos = sum(len(f[f"rig/stations/{s}/stage_angles"]) for s in f["rig/stations"])
        assert "truth" in f and "rig" in f["truth"]
    rig = pv.read(demo / "rig.vtp")
    # per stage position: 4 frustum edges, the image's outline as 4 segments, the projector;
    # per station its stage axis
    assert rig.n_lines == npos * 9 + 4, (rig.n_lines, npos)
    assert (np.asarray(rig.lines).reshape(-1, 3)[:, 0] == 2).all(), "every rig line has two points"
    assert pv.read(demo / "phantom_range_front_pos0.ply").n_points == nrange
    with h5py.File(demo / "phantom.h5", "r") as f:
        nsurf = f["fusion/surface_points"].shape[0]
        grid = f["fusion/block_grid"][()]
    assert pv.read(demo / "phantom_fused.ply").n_points == nsurf
    assert pv.read(demo / "phantom_fused.vtp").n_points == nsurf
    blocks = pv.read(demo / "phantom_fused_blocks.vti")
    assert tuple(blocks.dimensions) == tuple(int(g) + 1 for g in grid), blocks.dimensions
    mesh = pv.read(demo / "phantom_fused_mesh.ply")
    assert mesh.n_cells > 100_000 and mesh.n_open_edges == 0, (mesh.n_cells, mesh.n_open_edges)
    labels = pv.read(demo / "phantom_fused_labels.vtkhdf")
    lab = np.asarray(labels.cell_data["label"])
    assert int((lab == 2).sum()) == nsurf
    # the octree hexahedra: surface and object voxels only, the same solid volume
    hexes = pv.read(demo / "phantom_fused_voxels.vtu")
    hl = np.asarray(hexes.cell_data["label"])
    assert set(np.unique(hl)) <= {2, 3}, np.unique(hl)
    assert int((hl == 2).sum()) <= nsurf
    vol = float(hexes.compute_cell_sizes(length=False, area=False)["Volume"].sum())
    h = float(labels.spacing[0])
    want = float(((lab == 2) | (lab == 3)).sum()) * h**3
    assert abs(vol - want) <= 1e-4 * want, (vol, want)
    assert hexes.n_cells < ((lab == 2) | (lab == 3)).sum(), hexes.n_cells
    # the skin net: its surface and its springs
    with h5py.File(demo / "phantom.h5", "r") as f:
        nn = f["skin/net/nodes"].shape[0]
        ns = f["skin/net/springs"].shape[0]
        nf = f["skin/net/faces"].shape[0]
        assert f["skin/net/nodes"].attrs["units"] in (b"mm", "mm")
    for ext in ("ply", "vtp"):
        m = pv.read(demo / f"phantom_skin_net.{ext}")
        assert m.n_points == nn and m.n_cells == nf, (ext, m.n_points, m.n_cells)
        assert m.n_open_edges == 0, m.n_open_edges
    sp = pv.read(demo / "phantom_skin_springs.vtp")
    assert sp.n_points == nn and sp.n_lines == ns, (sp.n_points, sp.n_lines)
    assert float(np.asarray(sp.cell_data["rest"]).min()) > 0
    # the anatomy: bones and calf as closed meshes with a part id, joints, fat springs
    with h5py.File(demo / "phantom.h5", "r") as f:
        names = json.loads(f["anatomy/fat"].attrs["parts"])
        nj = f["anatomy/joints/centres"].shape[0]
        nfat = f["anatomy/fat/node"].shape[0]
        assert f["anatomy/fat/rest"].attrs["units"] in (b"mm", "mm")
    an = pv.read(demo / "phantom_anatomy.vtp")
    parts = np.unique(np.asarray(an.cell_data["part"]))
    assert len(parts) == len(names) - 1, (parts, names)  # all but the groove
    assert an.n_open_edges == 0, an.n_open_edges
    assert meshio.read(demo / "phantom_anatomy.obj").points.shape[0] == an.n_points
    j = pv.read(demo / "phantom_joints.vtp")
    assert j.n_points == nj and j.n_cells == nj
    fat = pv.read(demo / "phantom_fat.vtp")
    assert fat.n_lines == nfat == nn, (fat.n_lines, nfat, nn)


check("phantom skin, rig and range exports open in pyvista and meshio", phantom_exports)


def pose_exports():
    """The bent poses: the last step's skin, the step series as .pvd and temporal VTKHDF
    (VTK's own reader, step by step), the posed anatomy and fat, against h5py."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    with h5py.File(demo / "phantom.h5", "r") as f:
        g = f["poses/fig15"]
        nodes = g["nodes"][...]
        faces = f["skin/net/faces"].shape[0]
        assert g["angles"].attrs["units"] in (b"rad", "rad")
        joints = json.loads(g.attrs["joints"])
        ang = g["angles"][...]
        assert abs(np.degrees(ang[-1, joints.index("ankle")]) - 20) < 1e-9
        assert all(abs(np.degrees(ang[-1, joints.index(f"mtp{i}")]) - 20) < 1e-9 for i in range(1, 6))
        assert g["bones"].shape[1:] == (f["anatomy/bones/up"].shape[0], 3, 4)
        nparts = len(json.loads(f["anatomy/fat"].attrs["parts"]))
    steps = nodes.shape[0]
    last = pv.read(demo / "phantom_fig15.vtp")
    assert last.n_points == nodes.shape[1] and last.n_cells == faces
    assert np.abs(np.asarray(last.points) - nodes[-1]).max() < 1e-3
    assert "force" in last.point_data and "displacement" in last.point_data
    assert meshio.read(demo / "phantom_fig15.ply").points.shape[0] == nodes.shape[1]
    r = vtk.vtkHDFReader()
    r.SetFileName(str(demo / "phantom_fig15_steps.vtkhdf"))
    r.UpdateInformation()
    assert r.GetNumberOfSteps() == steps, (r.GetNumberOfSteps(), steps)
    for k in (0, steps // 2, steps - 1):
        r.SetStep(k)
        r.Update()
        pts = vtk_to_numpy(r.GetOutput().GetPoints().GetData())
        assert np.abs(pts - nodes[k]).max() < 1e-3, k
    pvd = pv.get_reader(demo / "phantom_fig15_steps.pvd")
    assert pvd.number_time_points == steps
    pvd.set_active_time_point(steps - 1)
    m = pvd.read()[0]
    assert np.abs(np.asarray(m.points) - nodes[-1]).max() < 1e-3
    an = pv.read(demo / "phantom_fig16_anatomy.vtp")
    assert len(np.unique(np.asarray(an.cell_data["part"]))) == nparts - 1
    assert an.n_open_edges == 0
    fat = pv.read(demo / "phantom_fig16_fat.vtp")
    assert fat.n_lines == nodes.shape[1]


check("pose exports: skin, .pvd and temporal VTKHDF steps, posed anatomy", pose_exports)


def subject_multiblock():
    """The whole subject as one VTKHDF MultiBlockDataSet: pyvista's reader finds a nested
    multiblock per stage, and each block's counts and points match the archive (h5py)."""
    m = pv.read(demo / "phantom_subject.vtkhdf")
    assert isinstance(m, pv.MultiBlock), type(m)
    with h5py.File(demo / "phantom.h5", "r") as f:
        want_stages = [g for g in ("rig", "truth", "range", "fusion", "skin", "anatomy", "poses") if g in f]
        assert list(m.keys()) == want_stages, (list(m.keys()), want_stages)
        nodes = f["skin/net/nodes"][...]
        skin = m["skin"]["skin"]
        assert skin.n_points == nodes.shape[0] and skin.n_cells == f["skin/net/faces"].shape[0]
        assert np.abs(np.asarray(skin.points) - nodes).max() < 1e-3
        assert m["skin"]["skin_springs"].n_lines == f["skin/net/springs"].shape[0]
        assert m["fusion"]["fusion_points"].n_points == f["fusion/surface_points"].shape[0]
        lab = m["fusion"]["fusion_labels"]
        assert int((np.asarray(lab.cell_data["label"]) == 2).sum()) == f["fusion/surface_points"].shape[0]
        for s in f["range"]:
            for p in f[f"range/{s}"]:
                n = int(f[f"range/{s}/{p}/valid"][()].astype(bool).sum())
                assert m["range"][f"range_{s}_{p}"].n_points == n, (s, p)
        assert m["truth"]["truth_skin"].n_points == f["truth/skin/vertices"].shape[0]
        assert m["anatomy"]["fat"].n_lines == f["anatomy/fat/node"].shape[0]
        assert m["anatomy"]["joints"].n_points == f["anatomy/joints/centres"].shape[0]
        poses = sorted(f["poses"])
        assert sorted(m["poses"].keys()) == [f"pose_{p}" for p in poses], list(m["poses"].keys())
        for p in poses:
            last = f[f"poses/{p}/nodes"][-1]
            assert np.abs(np.asarray(m["poses"][f"pose_{p}"].points) - last).max() < 1e-3, p


check("the whole subject as a VTKHDF MultiBlockDataSet opens in pyvista, block by block", subject_multiblock)


def verify_detects_flips():
    """`rangebody verify` passes on both demo archives; a byte flipped with h5py in one
    dataset of every group of a copy makes it fail, naming that dataset (and, in a sidecar,
    the sidecar's group first); the packed copy it came from passes."""
    import shutil
    import subprocess
    import tempfile

    exe = ROOT / "target" / "release" / "rangebody"

    def verify(a):
        r = subprocess.run([str(exe), "verify", str(a), "--json"], capture_output=True, text=True)
        v = json.loads(r.stdout)
        assert (r.returncode == 0) == v["verified"], (r.returncode, v)
        return v

    for a in (demo / "chessboard.h5", demo / "phantom.h5"):
        v = verify(a)
        assert v["verified"], (a.name, v["problems"][:5])
    def datasets(g, prefix=""):
        # h5py's visititems does not follow the external links to the sidecars; walk them
        out = []
        for k in g.keys():
            o = g[k]
            p = f"{prefix}{k}"
            if isinstance(o, h5py.Dataset):
                out.append(p)
            else:
                out.extend(datasets(o, p + "/"))
        return out

    def sidecar_group(p):
        parts = p.split("/")
        return "/" + "/".join(parts[:3]) if parts[0] in ("captures", "decode", "range") and len(parts) > 3 else None

    with tempfile.TemporaryDirectory() as tmp:
        packed = Path(tmp) / "packed.h5"
        subprocess.run([str(exe), "pack", str(demo / "chessboard.h5"), str(packed)], check=True)
        with h5py.File(demo / "chessboard.h5", "r") as f:
            paths = datasets(f)
        seen, sample = set(), []
        for p in paths:
            parent = p.rsplit("/", 1)[0]
            if parent not in seen and not p.startswith("provenance"):
                seen.add(parent)
                sample.append(p)
        assert len(sample) >= 5, sample
        assert any(sidecar_group(p) for p in sample), sample
        for k, p in enumerate(sample):
            # a subject of its own for each flip (its sidecars are new files, not the demo's)
            c = Path(tmp) / f"c{k}.h5"
            subprocess.run([str(exe), "unpack", str(packed), str(c)], check=True)
            with h5py.File(c, "r+") as f:
                d = f[p]
                a = d[...]
                if a.size == 0:
                    continue
                b = a.view(np.uint8).reshape(-1)
                b[0] ^= 1
                d[...] = a
                # a dataset reached through an external link lives in the sidecar's file,
                # which closing the root does not close: flush it, let it go
                d.file.flush()
                del d
            v = verify(c)
            tampered = [q["object"] for q in v["problems"] if q["kind"] == "tampered"]
            # in a sidecar, its file's checksum tells first, then the dataset's
            want = ([sidecar_group(p)] if sidecar_group(p) else []) + ["/" + p]
            assert tampered == want, (p, v["problems"][:3])
        assert verify(packed)["verified"]


check("verify: both archives pass; a byte flipped with h5py in any group is named", verify_detects_flips)

print(f"{passed} passed, {failed} failed")
sys.exit(1 if failed else 0)
