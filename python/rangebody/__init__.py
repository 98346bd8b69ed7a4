"""rangebody from Python: open an archive as pyvista objects and numpy arrays, run stages.

>>> import rangebody
>>> a = rangebody.open("demo/phantom.h5")
>>> a.skin                      # pyvista.PolyData: nodes, faces, Normals, degree, observed
>>> a.range("front", "pos0")    # a range image's valid points
>>> a.poses["fig15"].steps[-1]  # the bent skin's last step, with displacement
>>> a.run("fuse", voxel=1.0)    # a stage, through the rangebody binary

Archives are read with h5py (no second HDF5 library in the process); the binary the wheel
installs beside this package (``rangebody`` on the environment's PATH) runs the stages and
computes what the archive does not store.
"""
from __future__ import annotations

from typing import Any, Dict

from . import _binary
from ._archive import Archive, Pose, open
from ._binary import RangebodyError, find_binary

__all__ = ["Archive", "Pose", "RangebodyError", "open", "new", "simulate", "command", "find_binary"]

try:  # the installed distribution's version (the crate's, set by maturin)
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("rangebody")
except Exception:  # pragma: no cover - a source tree without the distribution
    __version__ = "0+unknown"


def new(path: Any, subject: str) -> Archive:
    """``rangebody new PATH --subject SUBJECT``: an empty archive, opened."""
    _binary.run_plain(["new", path, "--subject", subject])
    return Archive(path)


def simulate(path: Any, **options: Any) -> Archive:
    """``rangebody simulate PATH [--phantom vhf|analytic] [--crop MM] …``: renders a rig's
    captures of a phantom or a mesh (``subject_mesh=…``) into the archive, opened."""
    _binary.run_json(["simulate", path, *_binary.flags(options)])
    return Archive(path)


def command(*words: Any, **options: Any) -> Dict[str, Any]:
    """Any command with ``--json``, keyword arguments as flags (``command("import",
    "captures", a, folder, station="s0")``): its JSON report; :class:`RangebodyError` when
    it fails."""
    return _binary.run_json([*words, *_binary.flags(options)])
