"""The Python package against the binary's own exports.

For every artifact of the interchange table (docs/cli.md) an archive holds, the package's
pyvista object equals the artifact's export read by pyvista: the same points, the same cells
and the same point and cell arrays (names, dtypes, values). The archives: a small analytic
subject made here through the package's own wrappers (simulate, every stage), and, when
``RANGEBODY_TEST_EXPORTS`` names folders written by ``rangebody export ARCHIVE all DIR``
(``.ci/run`` passes the demo's), those archives too.

Run: ``pip install .[test] && pytest python/tests`` (or, in a source tree after ``cargo build
--release``, ``PYTHONPATH=python pytest python/tests``).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import pyvista as pv

import rangebody


# ---- the archives -------------------------------------------------------------------------


@pytest.fixture(scope="session")
def analytic(tmp_path_factory) -> Path:
    """The analytic phantom through every stage, by the package's wrappers."""
    d = tmp_path_factory.mktemp("analytic")
    a = rangebody.simulate(d / "a.h5", phantom="analytic", stations=2, positions=1)
    for stage, options in [
        ("decode", {}),
        ("triangulate", {}),
        ("fuse", {"voxel": 2.0}),
        ("skin", {"spacing": 4.0, "model": "cloth"}),
        ("fit", {}),
        ("deform", {"pose": "bend", "joint": ["ankle:15", "mtp:10"], "steps": 4}),
        ("measure", {"pose": ["bend"]}),
    ]:
        r = a.run(stage, **options)
        assert r["ok"] and r["records"], (stage, r)
    return a.path


def export_dirs(analytic: Path, tmp: Path):
    out = tmp / "analytic_table"
    if not (out / "manifest.json").exists():
        rangebody.command("export", analytic, "all", out, skip=["captures", "decode"])
    dirs = [out]
    for d in filter(None, os.environ.get("RANGEBODY_TEST_EXPORTS", "").split(os.pathsep)):
        dirs.append(Path(d))
    return dirs


@pytest.fixture(scope="session")
def tables(analytic, tmp_path_factory):
    """(archive, export folder, manifest cells by artifact) of every archive checked."""
    tmp = tmp_path_factory.mktemp("tables")
    out = []
    for d in export_dirs(analytic, tmp):
        manifest = json.loads((d / "manifest.json").read_text())
        by = {}
        for c in manifest["files"]:
            by.setdefault(c["artifact"], {})[c["format"]] = c
        out.append((Path(manifest["archive"]), d, by))
    return out


# ---- comparing ----------------------------------------------------------------------------


def assert_arrays(a, b, what):
    assert sorted(a.keys()) == sorted(b.keys()), (what, sorted(a.keys()), sorted(b.keys()))
    for k in a.keys():
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype, (what, k, x.dtype, y.dtype)
        assert x.shape == y.shape, (what, k, x.shape, y.shape)
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (what, k)


def assert_same(pkg: pv.DataSet, ref: pv.DataSet, what: str):
    """Points, cells, point and cell arrays equal; the field data too where the file has it."""
    assert type(pkg) is type(ref), (what, type(pkg), type(ref))
    if isinstance(ref, pv.ImageData):
        assert tuple(pkg.dimensions) == tuple(ref.dimensions), what
        assert np.allclose(pkg.origin, ref.origin) and np.allclose(pkg.spacing, ref.spacing), what
    else:
        assert np.array_equal(np.asarray(pkg.points), np.asarray(ref.points), equal_nan=True), what
        assert np.asarray(pkg.points).dtype == np.asarray(ref.points).dtype, what
    if isinstance(ref, pv.PolyData):
        for kind in ("verts", "lines", "faces"):
            assert np.array_equal(getattr(pkg, kind), getattr(ref, kind)), (what, kind)
    elif isinstance(ref, pv.UnstructuredGrid):
        assert np.array_equal(pkg.cells, ref.cells) and np.array_equal(pkg.celltypes, ref.celltypes), what
    assert_arrays(pkg.point_data, ref.point_data, f"{what} point data")
    assert_arrays(pkg.cell_data, ref.cell_data, f"{what} cell data")
    assert pkg.point_data.active_normals_name == ref.point_data.active_normals_name, what
    for k in ref.field_data.keys():
        if k == "source":  # the file names the archive as exported; the package its full path
            assert Path(str(ref.field_data[k][0])).name == Path(str(pkg.field_data[k][0])).name
        else:
            assert list(pkg.field_data[k]) == list(ref.field_data[k]), (what, k)


def steps_of(pvd: Path):
    r = pv.get_reader(str(pvd))
    out = []
    for k in range(r.number_time_points):
        r.set_active_time_point(k)
        out.append(r.read()[0])
    return out


def package_object(a: rangebody.Archive, artifact: str):
    """The package's object for an export's artifact name, and the format to compare with."""
    parts = artifact.split("/")
    if parts[0] == "range":
        return a.range(parts[1], parts[2]), "vtp"
    if parts[0] == "truth":
        return a.truth(parts[1]), "vtp"
    if parts[0] == "poses":
        pose = a.poses[parts[1]]
        rest = "/".join(parts[2:])
        get = {
            "": lambda: (pose.mesh, "vtp"),
            "steps": lambda: (pose.steps, "pvd"),
            "anatomy": lambda: (pose.anatomy, "vtp"),
            "fat": lambda: (pose.fat, "vtp"),
        }[rest]
        return get()
    # each read only when asked: an archive holds only some of them
    get = {
        "rig": lambda: (a.rig, "vtp"),
        "fusion": lambda: (a.fusion_points, "vtp"),
        "fusion/points": lambda: (a.fusion_points, "vtp"),
        "fusion/mesh": lambda: (a.fusion_mesh, "vtp"),
        "fusion/labels": lambda: (a.fusion_labels, "vti"),
        "fusion/blocks": lambda: (a.fusion_blocks, "vti"),
        "skin": lambda: (a.skin, "vtp"),
        "skin/springs": lambda: (a.springs, "vtp"),
        "anatomy": lambda: (a.anatomy, "vtp"),
        "anatomy/joints": lambda: (a.joints, "vtp"),
        "anatomy/fat": lambda: (a.fat, "vtp"),
    }[artifact]
    return get()


# ---- the tests ------------------------------------------------------------------------------


def test_every_artifact_equals_its_export(tables):
    checked = {}
    for arc, d, by in tables:
        a = rangebody.open(arc)
        for artifact, cells in by.items():
            row = next(iter(cells.values()))["row"]
            if row == "captures/S/P":
                s, p = artifact.split("/")[1:]
                ref = pv.read(d / cells["vti"]["files"][0])
                frames = a.frames(s, p)
                n, h, w = frames.shape
                v = np.asarray(ref.point_data["intensity"]).reshape(n, h, w)[:, ::-1, :]
                assert v.dtype == frames.dtype and np.array_equal(v, frames), artifact
            elif row == "decode/S/P":
                s, p = artifact.split("/")[1:3]
                dec = a.decode(s, p)
                assert "valid" in dec and dec["valid"].ndim == 2, artifact
            elif row == "subject":
                m = pv.read(d / cells["vtkhdf"]["files"][0])
                if "skin" in a:
                    assert np.array_equal(np.asarray(m["skin"]["skin"].points), np.asarray(a.skin.points))
            else:
                obj, fmt = package_object(a, artifact)
                files = cells[fmt]["files"]
                if fmt == "pvd":
                    ref = steps_of(d / files[0])
                    assert len(obj) == len(ref), artifact
                    for k, (x, y) in enumerate(zip(obj, ref)):
                        assert_same(x, y, f"{artifact} step {k}")
                else:
                    assert_same(obj, pv.read(d / files[0]), artifact)
            checked.setdefault(row, 0)
            checked[row] += 1
        a.close()
    # the analytic subject alone reaches every row of the table but the captures' and
    # decodes' (it is exported without them: 4 stations' stacks)
    rows = {r for r, _ in json.loads((tables[0][1] / "manifest.json").read_text())["table"]}
    assert rows - {"captures/S/P", "decode/S/P"} <= set(checked), sorted(rows - set(checked))
    print(json.dumps(checked, indent=1))


def test_units_and_provenance(analytic):
    a = rangebody.open(analytic)
    assert a.units("skin/net/nodes") == "mm"
    assert a.units("poses/bend/angles") == "rad"
    stages = {r["stage"] for r in a.provenance}
    assert {"simulate", "decode", "triangulate", "fuse", "skin", "fit", "deform", "measure"} <= stages, stages
    r = next(r for r in a.provenance if r["stage"] == "fuse")
    assert r["parameters"]["voxel"] == 2.0 and all(v.startswith("sha256:") for v in r["outputs"].values())
    m = a.measurements
    assert set(m) == {"rest", "bend"} and m["bend"]["foot_length_mm"].shape == (5,)
    assert a.skin.field_data["units"][0] == "mm"
    assert a.skin.point_data.active_normals_name == "Normals"


def test_stage_errors_raise_with_the_binarys_line(analytic, tmp_path):
    a = rangebody.open(analytic)
    with pytest.raises(rangebody.RangebodyError, match=r"--voxel 0: expected a number > 0"):
        a.run("fuse", voxel=0)
    with pytest.raises(FileNotFoundError):
        rangebody.open(tmp_path / "none.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(rangebody.RangebodyError, match="not an HDF5 archive"):
        rangebody.open(junk)
    b = rangebody.new(tmp_path / "b.h5", subject="empty")
    with pytest.raises(rangebody.RangebodyError, match="/skin"):
        b.run("fit")


def test_export_names_every_file_it_wrote(analytic, tmp_path):
    a = rangebody.open(analytic)
    files = a.export("poses/bend/steps", tmp_path / "bend.pvd")
    assert files[0] == tmp_path / "bend.pvd" and len(files) == 1 + a.poses["bend"].n_steps
    assert all(f.exists() for f in files)


def test_run_forgets_what_it_changed(analytic, tmp_path):
    rangebody._binary.run_plain(["copy", analytic, tmp_path / "c.h5"])
    a = rangebody.open(tmp_path / "c.h5")
    before = a.skin.n_points
    a.run("skin", spacing=6.0)
    assert a.skin.n_points < before
