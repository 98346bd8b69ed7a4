"""Every cell of the interchange table (docs/cli.md), opened by real readers.

Usage (after `rangebody export ARCHIVE all DIR` for each archive):
    python tests/python/check_table.py [--paraview PARAVIEW.json] DIR [DIR ...]

For every artifact of every DIR/manifest.json:
- the manifest has every format the table gives its row (the table comes with the manifest);
- pyvista (VTK 9.x) reads every file; all formats of an artifact give the same points, bit for
  bit (OBJ's shortest-round-trip decimals included; STL, which has no shared vertices, the same
  set of points), the same cells (connectivity) and the same arrays;
- the points, cells and arrays equal the archive's datasets, read with h5py, where the artifact
  is stored rather than computed (range images, truth meshes, fused points, skin, springs,
  joints, fat, poses and their steps, captures, decode previews, the whole subject);
- meshio reads .ply, .obj, .stl, .vtk and .vtu and finds the same points and cells (lines and
  vertices too, in .vtu);
- every VTK file (.vtk, .vtp, .vtu, .vti, .vts, .vtkhdf) carries the field data units = mm, the
  archive's subject and its path (strings; in .vtu and .vtk the strings' bytes, which meshio
  reads), and every mesh or point set with normals has them as its active normals (but the
  legacy unstructured .vtk, whose meshio reader has no NORMALS section);
- a range image's .vts is its grid at the measured points, pixels without a point hidden;
- with --paraview, the JSON tests/python/paraview_reads.py wrote from ParaView's own readers
  (pvpython) gives the same counts and bounds for every file, and for .vtkhdf exactly the
  behaviour docs/cli.md documents for ParaView 5.11.
Prints one line per artifact and a closing 'N passed, N failed'; exit 1 on any failure.
"""
import json
import sys
import traceback
from pathlib import Path

import h5py
import meshio
import numpy as np
import pyvista as pv
from PIL import Image

passed, failed = 0, 0


def check(name, fn):
    global passed, failed
    try:
        fn()
        print(f"ok   {name}", flush=True)
        passed += 1
    except (Exception, SystemExit):  # meshio exits on files it cannot read
        print(f"FAIL {name}", flush=True)
        traceback.print_exc()
        failed += 1


def f32(a):
    return np.ascontiguousarray(np.asarray(a), dtype=np.float32)


def read_pv(path, fmt):
    if fmt == "pvd":
        r = pv.get_reader(path)
        r.set_active_time_point(r.number_time_points - 1)
        return r.read()[0]
    return pv.read(path)


def cells_of(m):
    """(kind, flat connectivity with counts) of a pyvista dataset's cells."""
    if isinstance(m, pv.PolyData):
        if m.faces.size:
            return "polys", np.asarray(m.faces, dtype=np.int64)
        if m.n_lines:
            return "lines", np.asarray(m.lines, dtype=np.int64)
        return "verts", np.asarray(m.verts, dtype=np.int64)
    return "cells", np.asarray(m.cells, dtype=np.int64)


def as_triangles(m):
    kind, c = cells_of(m)
    assert kind in ("polys", "cells"), kind
    c = c.reshape(-1, 4)
    assert (c[:, 0] == 3).all(), "not all triangles"
    return c[:, 1:]


def as_pairs(m):
    kind, c = cells_of(m)
    c = c.reshape(-1, 3)
    assert (c[:, 0] == 2).all()
    return c[:, 1:]


def same_points_set(a, b):
    ua, ub = np.unique(f32(a), axis=0), np.unique(f32(b), axis=0)
    assert ua.shape == ub.shape and np.array_equal(ua, ub), (ua.shape, ub.shape)


def image_arrays(m):
    return {k: np.asarray(m.point_data[k]) for k in m.point_data.keys()}, {
        k: np.asarray(m.cell_data[k]) for k in m.cell_data.keys()
    }


MESH_ROWS = ("truth/NAME", "fusion/mesh", "skin", "anatomy", "poses/NAME", "poses/NAME/anatomy")


def field_strings(m):
    """The field data as strings (bytes arrays decoded)."""
    out = {}
    for k in m.field_data.keys():
        v = np.asarray(m.field_data[k])
        out[k] = bytes(v.astype(np.uint8)).decode() if v.dtype.kind in "iu" else str(v[0])
    return out


def check_conventions(arc, subject, f, m):
    """Field data and active normals of one VTK file."""
    blocks = [m] if not isinstance(m, pv.MultiBlock) else []
    for b in blocks:
        fd = field_strings(b)
        assert fd.get("units") == "mm", (f, fd)
        assert fd.get("subject") == subject, (f, fd)
        assert Path(fd.get("source", "")).resolve() == Path(arc).resolve(), (f, fd)
        if "Normals" in b.point_data.keys():
            legacy_grid = f == "vtk" and isinstance(b, pv.UnstructuredGrid)
            want = None if legacy_grid else "Normals"
            assert b.point_data.active_normals_name == want, (f, b.point_data.active_normals_name)


def check_artifact(d, arc, table, cells, paraview):
    row = cells[0]["row"]
    name = cells[0]["artifact"]
    formats = [c["format"] for c in cells]
    assert sorted(formats) == sorted(table[row]), (formats, table[row])
    files = {c["format"]: [d / f for f in c["files"]] for c in cells}
    read = {f: read_pv(files[f][0], f) for f in formats if f != "png"}
    with h5py.File(arc, "r") as h:
        subject = h.attrs["subject"]
        subject = subject.decode() if isinstance(subject, bytes) else str(subject)
    for f, m in read.items():
        # PLY, OBJ and STL have no field data; the subject's blocks and the temporal steps'
        # VTKHDF are left out (the .pvd's step files are checked)
        if f not in ("ply", "obj", "stl") and row != "subject" and (row, f) != ("poses/NAME/steps", "vtkhdf"):
            if f == "vtkhdf" and isinstance(m, pv.ImageData):
                # ImageData VTKHDF: the strings are attributes of /VTKHDF (ParaView 5.11
                # fails on an image's FieldData)
                with h5py.File(files[f][0], "r") as v:
                    got = {k: (x.decode() if isinstance(x, bytes) else str(x)) for k, x in v["VTKHDF"].attrs.items()}
                assert got.get("units") == "mm" and got.get("subject") == subject, (f, got)
                continue
            check_conventions(arc, subject, f, m)

    # ---- formats agree with each other ----
    if row in MESH_ROWS:
        ref = read["vtp"]
        tri = as_triangles(ref)
        for f, m in read.items():
            if f == "stl":
                # VTK merges the corners and drops triangles that then repeat a point
                same_points_set(m.points, ref.points)
                p = f32(ref.points)
                a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
                deg = int(((a == b).all(1) | (b == c).all(1) | (a == c).all(1)).sum())
                assert ref.n_cells - deg <= m.n_cells <= ref.n_cells, (m.n_cells, ref.n_cells, deg)
                continue
            assert np.array_equal(f32(m.points), f32(ref.points)), f
            assert np.array_equal(as_triangles(m), tri), f
        for k in ref.point_data.keys():
            for f in ("vtu", "vtkhdf"):
                assert np.array_equal(np.asarray(read[f].point_data[k]), np.asarray(ref.point_data[k])), (f, k)
        for k in ref.cell_data.keys():
            for f in ("vtu", "vtkhdf"):
                assert np.array_equal(np.asarray(read[f].cell_data[k]), np.asarray(ref.cell_data[k])), (f, k)
    elif row in ("rig", "skin/springs", "anatomy/joints", "anatomy/fat", "poses/NAME/fat"):
        ref = read["vtp"]
        kind, conn = cells_of(ref)
        for f, m in read.items():
            assert np.array_equal(f32(m.points), f32(ref.points)), f
            if isinstance(m, pv.PolyData):
                assert cells_of(m)[0] == kind and np.array_equal(cells_of(m)[1], conn), f
            else:  # the .vtu: an UnstructuredGrid of lines (VTK_LINE) or vertices
                assert np.array_equal(np.asarray(m.cells, dtype=np.int64), conn), f
                want = 3 if kind == "lines" else 1
                assert (np.asarray(m.celltypes) == want).all(), (f, set(np.asarray(m.celltypes)))
                for k in ref.cell_data.keys():
                    assert np.array_equal(np.asarray(m.cell_data[k]), np.asarray(ref.cell_data[k])), (f, k)
            for k in ref.cell_data.keys():
                if isinstance(m, pv.PolyData):
                    assert np.array_equal(np.asarray(m.cell_data[k]), np.asarray(ref.cell_data[k])), (f, k)
    elif row in ("range/S/P", "fusion/points"):
        ref = read["vtp"]
        for f, m in read.items():
            if f in ("vti", "vts", "vtkhdf"):
                continue
            assert np.array_equal(f32(m.points), f32(ref.points)), f
            assert m.n_cells == ref.n_points, (f, m.n_cells)
    if row in ("range/S/P", "captures/S/P", "fusion/labels", "fusion/blocks"):
        ref = read["vti"]
        pd, cd = image_arrays(ref)
        for f in ("vtkhdf", "vtk"):
            if f not in read or isinstance(read[f], pv.UnstructuredGrid):
                continue
            m = read[f]
            assert tuple(m.dimensions) == tuple(ref.dimensions), f
            assert np.allclose(m.origin, ref.origin) and np.allclose(m.spacing, ref.spacing), f
            p2, c2 = image_arrays(m)
            assert p2.keys() == pd.keys() and c2.keys() == cd.keys(), f
            for k in pd:
                assert np.array_equal(p2[k], pd[k], equal_nan=p2[k].dtype.kind == "f"), (f, k)
            for k in cd:
                assert np.array_equal(c2[k], cd[k]), (f, k)
    if row in ("fusion/labels", "fusion/blocks"):
        a, b = read["vtk"], read["vtu"]
        assert np.array_equal(f32(a.points), f32(b.points))
        assert np.array_equal(np.asarray(a.cells), np.asarray(b.cells))
        k = "label" if row == "fusion/labels" else b.cell_data.keys()[0]
        assert np.array_equal(np.asarray(a.cell_data[k]), np.asarray(b.cell_data[k]))

    # ---- against the archive ----
    with h5py.File(arc, "r") as h:
        if row == "range/S/P":
            pts, valid = h[f"{name}/points"][()], h[f"{name}/valid"][()].astype(bool)
            assert np.array_equal(f32(read["ply"].points), pts[valid])
            g = np.asarray(read["vti"].point_data["points"]).reshape(pts.shape)
            assert np.array_equal(g, pts, equal_nan=True)
            # the structured grid: the measured points, those not measured hidden
            s = read["vts"]
            assert tuple(s.dimensions) == (pts.shape[1], pts.shape[0], 1)
            assert np.array_equal(f32(s.points), pts.reshape(-1, 3), equal_nan=True)
            assert np.array_equal(np.asarray(s.point_data["valid"]), valid.ravel().astype(np.uint8))
            if (~valid).any():
                ghost = np.asarray(s.point_data["vtkGhostType"])
                assert np.array_equal(ghost == 2, ~valid.ravel())
            assert np.allclose(s.bounds, read["vtp"].bounds), (s.bounds, read["vtp"].bounds)
        elif row == "truth/NAME":
            v, t = h[f"{name}/vertices"][()], h[f"{name}/triangles"][()]
            assert np.array_equal(f32(read["ply"].points), f32(v))
            assert np.array_equal(as_triangles(read["ply"]), t.astype(np.int64))
        elif row == "fusion/points":
            assert np.array_equal(f32(read["ply"].points), h["fusion/surface_points"][()])
        elif row == "fusion/labels":
            lab = np.asarray(read["vti"].cell_data["label"])
            assert int((lab == 2).sum()) == h["fusion/surface_points"].shape[0]
        elif row in ("skin", "poses/NAME"):
            nodes = h["skin/net/nodes"][()] if row == "skin" else h[f"{name}/nodes"][-1]
            assert np.array_equal(f32(read["ply"].points), f32(nodes))
            assert np.array_equal(as_triangles(read["ply"]), h["skin/net/faces"][()].astype(np.int64))
            if row == "skin" and "skin/net/observed" in h:
                # a sampled net's flags: the VTP as pyvista reads it, the PLY as meshio does
                # (VTK's PLY reader keeps only positions, normals, colours and texture)
                want = h["skin/net/observed"][()]
                assert np.array_equal(np.asarray(read["vtp"].point_data["observed"]), want)
                ply = meshio.read(files["ply"][0]).point_data["observed"]
                assert np.array_equal(np.asarray(ply).astype(np.uint8), want)
        elif row == "skin/springs":
            assert np.array_equal(f32(read["vtp"].points), f32(h["skin/net/nodes"][()]))
            assert np.array_equal(as_pairs(read["vtp"]), h["skin/net/springs"][()].astype(np.int64))
        elif row == "anatomy/joints":
            assert np.array_equal(f32(read["vtp"].points), f32(h["anatomy/joints/centres"][()]))
        elif row in ("anatomy/fat", "poses/NAME/fat"):
            assert read["vtp"].n_lines == h["anatomy/fat/node"].shape[0]
        elif row == "poses/NAME/steps":
            nodes = h[f"{name.rsplit('/', 1)[0]}/nodes"][()]
            assert np.array_equal(f32(read["pvd"].points), f32(nodes[-1]))
            r = pv.get_reader(files["pvd"][0])
            assert r.number_time_points == nodes.shape[0]
            import vtk
            from vtk.util.numpy_support import vtk_to_numpy

            hr = vtk.vtkHDFReader()
            hr.SetFileName(str(files["vtkhdf"][0]))
            hr.UpdateInformation()
            assert hr.GetNumberOfSteps() == nodes.shape[0]
            for k in (0, nodes.shape[0] // 2, nodes.shape[0] - 1):
                hr.SetStep(k)
                hr.Update()
                assert np.array_equal(vtk_to_numpy(hr.GetOutput().GetPoints().GetData()), f32(nodes[k])), k
        elif row == "captures/S/P":
            ref = h[f"{name}/frames"][()]
            n, hh, w = ref.shape
            m = read["vti"]
            assert tuple(m.dimensions) == (w, hh, n)
            v = np.asarray(m.point_data["intensity"])
            assert v.dtype == ref.dtype and np.array_equal(v.reshape(n, hh, w)[:, ::-1, :], ref)
            pngs = sorted(p for p in files["png"] if p.suffix == ".png")
            assert len(pngs) == n
            for i in (0, n // 2, n - 1):
                assert np.array_equal(np.asarray(Image.open(pngs[i])), ref[i]), i
        elif row == "decode/S/P":
            shape = h[f"{name}/valid"].shape
            pngs = files["png"]
            assert len(pngs) >= 3, pngs
            for p in pngs:
                im = Image.open(p)
                assert im.size == (shape[1], shape[0]), (p, im.size)
        elif row == "subject":
            m = read["vtkhdf"]
            assert isinstance(m, pv.MultiBlock)
            stages = [g for g in ("rig", "truth", "range", "fusion", "skin", "anatomy", "poses") if g in h]
            assert list(m.keys()) == stages, (list(m.keys()), stages)
            if "skin" in h:
                assert np.array_equal(f32(m["skin"]["skin"].points), f32(h["skin/net/nodes"][()]))

    # ---- meshio ----
    for f in ("ply", "obj", "stl", "vtk", "vtu"):
        if f not in read or row in ("captures/S/P",) or isinstance(read[f], pv.ImageData):
            continue
        if f == "vtk" and (row == "rig" or isinstance(read[f], pv.PolyData)):
            # meshio 5 reads no legacy POLYDATA (springs, joints, fat) and no polylines
            # (the rig's legacy file); docs/cli.md says so
            try:
                meshio.read(files[f][0])
            except (Exception, SystemExit):
                continue
            raise AssertionError(f"meshio now reads {files[f][0]}: docs/cli.md says it does not")
        mm = meshio.read(files[f][0])
        if f == "vtu":
            assert bytes(np.asarray(mm.field_data["units"]).astype(np.uint8)).decode() == "mm", f
        if f == "stl":  # every triangle written, corners unshared
            assert sum(len(c.data) for c in mm.cells) == read["vtp"].n_cells
            same_points_set(mm.points, read["vtp"].points)
            continue
        assert np.array_equal(f32(mm.points), f32(read[f].points)), f
        n = sum(len(c.data) for c in mm.cells)
        assert n == read[f].n_cells or (n == 0 and f == "ply"), (f, n, read[f].n_cells)

    # ---- ParaView ----
    if paraview is not None:
        for f, m in read.items():
            p = paraview[str(files[f][0].resolve())]
            if f == "vtkhdf":
                expect_paraview_511_vtkhdf(row, m, p)
                continue
            assert "error" not in p, (f, p)
            if isinstance(m, pv.MultiBlock):
                continue
            # ParaView's PLY reader makes no vertex cells for a point cloud; pyvista does
            cells = 0 if f == "ply" and row in ("range/S/P", "fusion/points") else m.n_cells
            assert (p["points"], p["cells"]) == (m.n_points, cells), (f, p, m.n_points, cells)
            if m.n_points:
                assert np.allclose(p["bounds"], m.bounds, rtol=0, atol=1e-3), (f, p["bounds"], m.bounds)


def expect_paraview_511_vtkhdf(row, m, p):
    """ParaView 5.11 (VTK 9.2) and VTKHDF, as docs/cli.md states: it opens `.hdf`, not
    `.vtkhdf`, by extension; its reader (opened explicitly) reads 3-D ImageData with point
    data (the capture stacks); it aborts on 2-D ImageData (range images), fails on cell data
    (fusion labels and blocks), and reads no PolyData, temporal or MultiBlock VTKHDF."""
    assert p.get("by_extension") == "no reader", p
    if row == "captures/S/P":
        assert "error" not in p, p
        assert (p["points"], p["cells"]) == (m.n_points, m.n_cells), p
    elif row == "range/S/P":
        assert p.get("error") == "crashed", p
    elif row in ("fusion/labels", "fusion/blocks"):
        assert "error" in p, p
    else:
        assert "error" in p, p


def main():
    args = sys.argv[1:]
    paraview = None
    if args and args[0] == "--paraview":
        paraview = json.loads(Path(args[1]).read_text())
        args = args[2:]
    for d in map(Path, args):
        manifest = json.loads((d / "manifest.json").read_text())
        arc = Path(manifest["archive"])
        table = {row: formats for row, formats in manifest["table"]}
        by_artifact = {}
        for c in manifest["files"]:
            by_artifact.setdefault(c["artifact"], []).append(c)
        for name, cells in by_artifact.items():
            check(
                f"{d.name}: {name} ({', '.join(c['format'] for c in cells)})",
                lambda: check_artifact(d, arc, table, cells, paraview),
            )
    print(f"{passed} passed, {failed} failed")
    sys.exit(1 if failed else 0)


main()
