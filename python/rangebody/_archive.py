"""An archive opened for reading: its artifacts as pyvista objects and numpy arrays.

What the archive stores is read with h5py and assembled exactly as ``rangebody export`` writes
it (the same points as float32, the same cells and the same arrays, so that a ``.vtp`` export
read by pyvista and the object here are equal). What the binary computes on export (meshes
of the fused solid, of the generalized-cylinder bones and the calf, the rig's frusta, the
fusion's voxel labels, a pose's residual forces and posed parts) is exported by the binary
into a temporary file and read back, so that it is computed in one place only.
"""
from __future__ import annotations

import json
import os
import tempfile
from functools import cached_property
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Optional, Tuple, Union

import h5py
import numpy as np
import pyvista as pv

from . import _binary

PathLike = Union[str, os.PathLike]


def _f32(a: Any) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a), dtype=np.float32)


def _cells(size: int, conn: np.ndarray) -> np.ndarray:
    """VTK's flat cell array (count, ids …) of cells of ``size`` points each."""
    conn = np.asarray(conn, dtype=np.int64).reshape(-1, size)
    return np.hstack([np.full((conn.shape[0], 1), size, dtype=np.int64), conn]).ravel()


def _vertices(points: np.ndarray) -> pv.PolyData:
    """A point cloud with one vertex cell per point (as the exports write it)."""
    m = pv.PolyData()
    m.points = _f32(points)
    m.verts = _cells(1, np.arange(len(points)))
    return m


def _mesh(points: np.ndarray, triangles: np.ndarray) -> pv.PolyData:
    m = pv.PolyData()
    m.points = _f32(points)
    m.faces = _cells(3, triangles)
    return m


def _lines(points: np.ndarray, pairs: np.ndarray) -> pv.PolyData:
    m = pv.PolyData()
    m.points = _f32(points)
    m.lines = _cells(2, pairs)
    return m


def _normals(m: pv.DataSet, normals: np.ndarray) -> None:
    """Sets ``Normals`` as the active normals."""
    m.point_data["Normals"] = _f32(normals)
    m.point_data.active_normals_name = "Normals"


class Pose:
    """A pose (``/poses/NAME``): the skin at every step of the bend, the joints' angles,
    and the posed anatomy and fat."""

    def __init__(self, archive: "Archive", name: str):
        self._a = archive
        self.name = name

    def __repr__(self) -> str:
        return f"<rangebody.Pose {self.name!r}: {self.n_steps} steps>"

    @property
    def _group(self) -> str:
        return f"poses/{self.name}"

    @cached_property
    def n_steps(self) -> int:
        with self._a._h5() as h:
            return int(h[f"{self._group}/nodes"].shape[0])

    @cached_property
    def joints(self) -> List[str]:
        """The joints' names, the columns of :attr:`angles`."""
        return self._a._names(f"{self._group}", "joints")

    @cached_property
    def angles(self) -> np.ndarray:
        """Each step's joint angles (radians), steps × joints."""
        return self._a.array(f"{self._group}/angles")

    def nodes(self, step: int = -1) -> np.ndarray:
        """The skin's nodes at ``step`` (mm, float64), nodes × 3."""
        with self._a._h5() as h:
            return h[f"{self._group}/nodes"][step]

    def step(self, k: int) -> pv.PolyData:
        """The skin at step ``k`` (as each ``.vtp`` of the ``steps`` export): point data
        ``displacement``, mm from rest."""
        return self._steps([k])[0]

    @property
    def steps(self) -> List[pv.PolyData]:
        """Every step's skin, step 0 (the start) first."""
        return self._steps(range(self.n_steps))

    def _steps(self, ks) -> List[pv.PolyData]:
        """The skins of steps ``ks``, the rest nodes and the faces read once."""
        out = []
        with self._a._h5() as h:
            rest = h["skin/net/nodes"][()]
            faces = h["skin/net/faces"][()]
            for k in ks:
                nodes = h[f"{self._group}/nodes"][k]
                m = _mesh(nodes, faces)
                m.point_data["displacement"] = _f32(np.sqrt(((nodes - rest) ** 2).sum(axis=1)))
                out.append(self._a._field(m))
        return out

    @cached_property
    def mesh(self) -> pv.PolyData:
        """The last step's skin with ``displacement`` and ``force`` (the net force left on each
        node, N; computed by the binary)."""
        return self._a._exported(self._group, "vtp")

    @cached_property
    def anatomy(self) -> pv.PolyData:
        """The posed bones and calf, cell data ``part`` (computed by the binary)."""
        return self._a._exported(f"{self._group}/anatomy", "vtp")

    @cached_property
    def fat(self) -> pv.PolyData:
        """The posed fat springs as lines (computed by the binary)."""
        return self._a._exported(f"{self._group}/fat", "vtp")


class Archive:
    """A rangebody archive (an HDF5 file and its sidecar folder), opened read-only.

    Each property reads when first asked and keeps the result. Meshes are
    :class:`pyvista.PolyData` in world millimetres (z up) with their arrays and active normals,
    and field data ``units``, ``subject`` and ``source``. Stages run through the binary with
    :meth:`run`.
    """

    def __init__(self, path: PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such archive")
        try:
            with self._h5() as h:
                self.attrs: Dict[str, Any] = {k: _plain(v) for k, v in h.attrs.items()}
        except OSError as e:
            raise _binary.RangebodyError(f"{self.path}: not an HDF5 archive ({e})") from e
        if self.attrs.get("schema") != "rangebody":
            raise _binary.RangebodyError(
                f"{self.path}: not a rangebody archive (root attribute schema = {self.attrs.get('schema')!r})"
            )
        self._tmp: Optional[tempfile.TemporaryDirectory] = None

    def __repr__(self) -> str:
        return f"<rangebody.Archive {str(self.path)!r}: subject {self.subject!r}, {', '.join(self.groups())}>"

    def _h5(self) -> h5py.File:
        return h5py.File(self.path, "r")

    # ---- general ----------------------------------------------------------------------

    @property
    def subject(self) -> str:
        return str(self.attrs.get("subject", ""))

    def groups(self) -> List[str]:
        """The top-level groups present (``captures``, ``range``, ``fusion``, ``skin`` …)."""
        with self._h5() as h:
            return [k for k in h.keys()]

    def __contains__(self, name: str) -> bool:
        with self._h5() as h:
            return name.strip("/") in h

    def array(self, name: str) -> np.ndarray:
        """Any dataset as a numpy array (``archive.array('skin/net/k')``)."""
        with self._h5() as h:
            if name.strip("/") not in h:
                raise KeyError(f"{self.path}: no dataset /{name.strip('/')}")
            return h[name.strip("/")][()]

    def units(self, name: str) -> str:
        """The ``units`` attribute of a dataset (``mm``, ``rad``, ``px``, ``1`` …)."""
        with self._h5() as h:
            return str(_plain(h[name.strip("/")].attrs.get("units", "")))

    def _names(self, group: str, attr: str = "names") -> List[str]:
        with self._h5() as h:
            v = _plain(h[group].attrs[attr])
        return list(json.loads(v)) if isinstance(v, str) and v.startswith("[") else list(v)

    def _field(self, m: pv.DataSet) -> pv.DataSet:
        """The field data every export carries; no active scalars (as the files have none)."""
        m.set_active_scalars(None)
        m.field_data["units"] = np.array(["mm"])
        m.field_data["subject"] = np.array([self.subject])
        m.field_data["source"] = np.array([str(self.path.resolve())])
        return m

    @cached_property
    def provenance(self) -> List[Dict[str, Any]]:
        """Every provenance record, as dicts: ``stage``, ``output``, ``parameters``,
        ``inputs`` / ``outputs`` (dataset → checksum), ``command`` and the tool version."""
        out = []
        with self._h5() as h:
            if "provenance" not in h:
                return out
            for stage in h["provenance"].keys():
                g = h["provenance"][stage]
                records = json.loads(_plain(g.attrs["records"]))
                for output, r in records.items():
                    r = dict(r)
                    r.setdefault("stage", stage)
                    r.setdefault("output", output)
                    out.append(r)
        return out

    # ---- captures and range images ----------------------------------------------------

    def pairs(self, top: str) -> List[Tuple[str, str]]:
        """The (station, position) pairs under ``captures``, ``decode`` or ``range``."""
        with self._h5() as h:
            if top not in h:
                return []
            return [(s, p) for s in h[top].keys() for p in h[top][s].keys()]

    def frames(self, station: str, position: str) -> np.ndarray:
        """A capture's frames, frames × rows × columns, in the captured dtype."""
        return self.array(f"captures/{station}/{position}/frames")

    def decode(self, station: str, position: str) -> Dict[str, np.ndarray]:
        """A decode's datasets (``column``, ``row``, ``valid``, ``contrast`` …) by name."""
        with self._h5() as h:
            g = h[f"decode/{station}/{position}"]
            return {k: g[k][()] for k in g.keys() if isinstance(g[k], h5py.Dataset)}

    def range(self, station: str, position: str) -> pv.PolyData:
        """A range image's valid points (as ``export range/S/P OUT.vtp``): a vertex per point,
        point data ``Normals`` (active; zero where the image has none), ``pixel_row``,
        ``pixel_col``."""
        g = f"range/{station}/{position}"
        with self._h5() as h:
            pts = h[f"{g}/points"][()]
            valid = h[f"{g}/valid"][()].astype(bool)
            nrm = h[f"{g}/normals"][()] if f"{g}/normals" in h else None
        rows, cols = np.nonzero(valid)
        m = _vertices(pts[valid])
        if nrm is not None:
            n = nrm[valid]
            n[~np.isfinite(n).all(axis=1)] = 0.0
            _normals(m, n)
        m.point_data["pixel_row"] = rows.astype(np.int32)
        m.point_data["pixel_col"] = cols.astype(np.int32)
        return self._field(m)

    def range_grid(self, station: str, position: str) -> pv.StructuredGrid:
        """A range image as a structured grid of columns × rows points (``.vts``): pixels
        without a point are hidden (``vtkGhostType``), their coordinates NaN; point data
        ``valid`` and ``Normals``."""
        g = f"range/{station}/{position}"
        with self._h5() as h:
            pts = h[f"{g}/points"][()]
            valid = h[f"{g}/valid"][()]
            nrm = h[f"{g}/normals"][()] if f"{g}/normals" in h else None
        rows, cols = valid.shape
        s = pv.StructuredGrid()
        s.dimensions = (cols, rows, 1)
        s.points = _f32(pts.reshape(-1, 3))
        s.point_data["valid"] = valid.ravel()
        if nrm is not None:
            _normals(s, nrm.reshape(-1, 3))
        hidden = np.flatnonzero(valid.ravel() == 0)
        if hidden.size:
            ghost = np.zeros(rows * cols, dtype=np.uint8)
            ghost[hidden] = 2  # vtkDataSetAttributes::HIDDENPOINT
            s.point_data["vtkGhostType"] = ghost
        return self._field(s)

    # ---- fusion -------------------------------------------------------------------------

    @cached_property
    def fusion_points(self) -> pv.PolyData:
        """The fused surface points: vertices, active ``Normals``, ``count``, ``spread``."""
        with self._h5() as h:
            p = h["fusion/surface_points"][()]
            n = h["fusion/surface_normals"][()]
            count = h["fusion/surface_counts"][()]
            spread = h["fusion/surface_spread"][()]
        m = _vertices(p)
        _normals(m, n)
        m.point_data["count"] = count.astype(np.uint32)
        m.point_data["spread"] = _f32(spread)
        return self._field(m)

    @cached_property
    def fusion_mesh(self) -> pv.PolyData:
        """The fused solid's closed surface (``/fusion/mesh``), point data ``observed``; for an
        archive fused before ``run fuse`` stored it, computed by the binary."""
        with self._h5() as h:
            if "fusion/mesh" not in h:
                g = None
            else:
                g = h["fusion/mesh"]
                m = _mesh(g["vertices"][()], g["faces"][()])
                m.point_data["observed"] = g["observed"][()].astype(np.uint8)
        if g is None:
            return self._exported("fusion/mesh", "vtp")
        return self._field(m)

    @cached_property
    def fusion_labels(self) -> pv.ImageData:
        """The octree's labels per voxel (0 unseen, 1 space, 2 surface, 3 object), cell data
        ``label`` (computed by the binary)."""
        return self._exported("fusion/labels", "vti")

    @cached_property
    def fusion_blocks(self) -> pv.ImageData:
        """The octree's blocks (one cell per block: surface where a split block holds surface
        voxels, else its most common label; computed by the binary)."""
        return self._exported("fusion/blocks", "vti")

    # ---- skin ---------------------------------------------------------------------------

    @cached_property
    def skin(self) -> pv.PolyData:
        """The skin net's surface: nodes and faces, active ``Normals``, ``degree`` (springs per
        node) and, for a sampled skin, ``observed``."""
        with self._h5() as h:
            g = h["skin/net"]
            m = _mesh(g["nodes"][()], g["faces"][()])
            _normals(m, g["normals"][()])
            m.point_data["degree"] = g["degree"][()].astype(np.uint32)
            if "observed" in g and g["observed"].shape[0]:
                m.point_data["observed"] = g["observed"][()].astype(np.uint8)
        return self._field(m)

    @cached_property
    def springs(self) -> pv.PolyData:
        """The skin's springs as lines: point data ``degree``, cell data ``rest`` (mm)."""
        with self._h5() as h:
            g = h["skin/net"]
            m = _lines(g["nodes"][()], g["springs"][()])
            m.point_data["degree"] = g["degree"][()].astype(np.uint32)
            m.cell_data["rest"] = _f32(g["rest"][()])
        return self._field(m)

    @cached_property
    def spring_stiffness(self) -> np.ndarray:
        """Each spring's stiffness k (N/mm), in the order of :attr:`springs`' lines."""
        return self.array("skin/net/k")

    # ---- anatomy -----------------------------------------------------------------------

    @cached_property
    def anatomy(self) -> pv.PolyData:
        """The fitted bones and calf muscle as closed meshes, cell data ``part`` (the index in
        :attr:`parts`; computed by the binary from the generalized cylinders)."""
        return self._exported("anatomy", "vtp")

    @cached_property
    def parts(self) -> List[str]:
        """The anatomy's parts (bones, then muscles), the values of ``part``."""
        return self._names("anatomy/fat", "parts")

    @cached_property
    def missing(self) -> List[str]:
        """What the fit left out, each with its reason (a scan cut below the knee …)."""
        return self._names("anatomy", "missing")

    @cached_property
    def joints(self) -> pv.PolyData:
        """The fitted joints as vertices: point data ``joint`` (the row in
        :attr:`joint_names`) and ``axis``."""
        with self._h5() as h:
            c = h["anatomy/joints/centres"][()]
            ax = h["anatomy/joints/axes"][()]
        m = _vertices(c)
        m.point_data["joint"] = np.arange(len(c), dtype=np.uint32)
        m.point_data["axis"] = _f32(ax)
        return self._field(m)

    @cached_property
    def joint_names(self) -> List[str]:
        return self._names("anatomy/joints")

    @cached_property
    def fat(self) -> pv.PolyData:
        """Fat springs as lines from each skin node to its anchor on a bone or the calf: cell
        data ``part`` and ``rest`` (mm)."""
        with self._h5() as h:
            nodes = h["skin/net/nodes"][()]
            anchor = h["anatomy/fat/anchor"][()]
            node = h["anatomy/fat/node"][()].astype(np.int64)
            part = h["anatomy/fat/part"][()]
            rest = h["anatomy/fat/rest"][()]
        n = len(nodes)
        pairs = np.stack([node, n + np.arange(len(node))], axis=1)
        m = _lines(np.vstack([nodes, anchor]), pairs)
        m.cell_data["part"] = part.astype(np.uint32)
        m.cell_data["rest"] = _f32(rest)
        return self._field(m)

    # ---- poses, truth, rig, measurements ------------------------------------------------

    @cached_property
    def poses(self) -> Mapping[str, Pose]:
        """The poses by name (``archive.poses['fig15'].steps``)."""
        with self._h5() as h:
            names = list(h["poses"].keys()) if "poses" in h else []
        return {n: Pose(self, n) for n in names}

    def truth(self, name: str = "skin") -> pv.PolyData:
        """A truth mesh (``/truth/NAME``: the simulated subject's skin, bones, muscles or an
        imported reference)."""
        with self._h5() as h:
            g = h[f"truth/{name}"]
            m = _mesh(g["vertices"][()], g["triangles"][()])
        return self._field(m)

    @cached_property
    def rig(self) -> pv.PolyData:
        """The rig as lines: each camera's frustum, its projector and stage axis; cell data
        ``part`` (0 camera, 1 projector, 2 stage axis) and ``station`` (computed by the
        binary from the calibration)."""
        return self._exported("rig", "vtp")

    @cached_property
    def measurements(self) -> Dict[str, Dict[str, np.ndarray]]:
        """The foot's measurements per state (``rest``, each measured pose): each dataset
        (``foot_length_mm`` …) a value per step."""
        out: Dict[str, Dict[str, np.ndarray]] = {}
        with self._h5() as h:
            if "measurements" not in h:
                return out
            for state, g in h["measurements"].items():
                out[state] = {k: g[k][()] for k in g.keys()}
        return out

    # ---- through the binary -------------------------------------------------------------

    def _exported(self, artifact: str, ext: str) -> pv.DataSet:
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="rangebody-")
        out = Path(self._tmp.name) / (artifact.replace("/", "_") + "." + ext)
        self.export(artifact, out)
        return pv.read(out)

    def export(self, artifact: str, out: PathLike, **options: Any) -> List[Path]:
        """``rangebody export ARCHIVE ARTIFACT OUT``: the files written."""
        r = _binary.run_json(["export", self.path, artifact, out, *_binary.flags(options)])
        # the report's summary says "wrote FILE" per file (a .pvd's steps, a decode's previews)
        files = [Path(l[len("wrote ") :]) for l in r.get("summary", []) if l.startswith("wrote ")]
        return files or [Path(out)]

    def run(self, stage: str, **options: Any) -> Dict[str, Any]:
        """Runs a stage on this archive through the binary (``a.run("fuse", voxel=1.0)``,
        ``a.run("deform", pose="bend", joint=["ankle:20"], param={"steps": 10})``) and returns
        its JSON report (``records``, ``summary``, ``seconds``). Raises
        :class:`~rangebody.RangebodyError` with the binary's one-line error. The properties read
        so far are forgotten, so that they are read again."""
        r = _binary.run_json(["run", stage, self.path, *_binary.flags(options)])
        self._forget()
        return r

    def _forget(self) -> None:
        for k in list(self.__dict__):
            if k not in ("path", "attrs", "_tmp"):
                del self.__dict__[k]

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "Archive":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _plain(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray) and v.dtype.kind in ("S", "O"):
        return [x.decode() if isinstance(x, bytes) else x for x in v.tolist()]
    if isinstance(v, np.generic):
        return v.item()
    return v


def open(path: PathLike) -> Archive:  # noqa: A001 - the package's verb, as h5py.File
    """Opens an archive for reading (``rangebody.open('demo/phantom.h5')``)."""
    return Archive(path)
