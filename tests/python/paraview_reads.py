"""ParaView's own readers on the files of `rangebody export ARCHIVE all DIR`.

Run with ParaView's Python (Debian's paraview 5.11: `pvpython`), no display needed:
    pvpython tests/python/paraview_reads.py OUT.json DIR [DIR ...]
For every file of every DIR/manifest.json (PNGs aside) it opens the file with `OpenDataFile`
(the reader ParaView's File > Open picks by extension), updates the pipeline and records what
ParaView made of it: the reader, the data class, the number of points and cells, the bounds,
or the error. A `.vtkhdf` file, which ParaView 5.11 has no reader for by extension, is also
opened with its VTKHDF reader explicitly, in a child pvpython (that reader aborts the process
on some files; the child's exit and log are recorded). check_table.py compares the JSON with
pyvista's reading of the same files.
"""
import json
import subprocess
import sys
from pathlib import Path

from paraview import servermanager
from paraview.simple import Delete, OpenDataFile, UpdatePipeline


def describe(src, out):
    if hasattr(src, "TimestepValues") and len(src.TimestepValues or []) > 1:
        t = list(src.TimestepValues)
        out["steps"] = len(t)
        UpdatePipeline(time=t[-1], proxy=src)
    else:
        UpdatePipeline(proxy=src)
    d = servermanager.Fetch(src)
    if d is None:
        out["error"] = "no output"
        return out
    out["class"] = d.GetClassName()
    out["points"] = d.GetNumberOfPoints()
    out["cells"] = d.GetNumberOfCells()
    if d.GetNumberOfPoints() > 0 and hasattr(d, "GetBounds"):
        out["bounds"] = list(d.GetBounds())
    return out


def read(path):
    out = {"file": str(path)}
    try:
        src = OpenDataFile(str(path))
        if src is None:
            out["error"] = "no reader"
            return out
        out["reader"] = src.GetXMLName()
        describe(src, out)
        Delete(src)
    except Exception as e:
        out["error"] = "no reader" if "No reader found" in str(e) else f"{type(e).__name__}: {e}"
    return out


def read_vtkhdf_here(path):
    """The child's side: ParaView's VTKHDF reader on one file, JSON on stdout."""
    from paraview.simple import VTKHDFReader

    out = {"file": str(path), "reader": "VTKHDFReader"}
    try:
        describe(VTKHDFReader(FileName=[str(path)]), out)
    except Exception as e:
        out["error"] = f"{type(e).__name__}: {e}"
    print("RESULT " + json.dumps(out), flush=True)


def read_vtkhdf(path):
    by_ext = read(path)
    r = subprocess.run(["pvpython", __file__, "--one", str(path)], capture_output=True, text=True, timeout=600)
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")]
    out = json.loads(line[-1][7:]) if line else {"file": str(path), "error": "crashed"}
    if r.returncode != 0 and "error" not in out:
        out["error"] = "crashed"
    out["exit"] = r.returncode
    out["by_extension"] = by_ext.get("error", by_ext.get("reader"))
    log = [x for x in r.stderr.splitlines() if "ERR" in x or "Unknown data set type" in x or "abort" in x.lower()]
    if log:
        out["log"] = "\n".join(log[-10:])
    if "error" not in out and log:
        out["error"] = log[-1]
    return out


def main():
    if sys.argv[1] == "--one":
        read_vtkhdf_here(sys.argv[2])
        return
    out_json = Path(sys.argv[1])
    results = {}
    for d in map(Path, sys.argv[2:]):
        manifest = json.loads((d / "manifest.json").read_text())
        for cell in manifest["files"]:
            if cell["format"] == "png":
                continue  # pictures and frame folders: PIL's, in check_table.py
            first = (d / cell["files"][0]).resolve()  # a .pvd's steps are read through it
            r = read_vtkhdf(first) if cell["format"] == "vtkhdf" else read(first)
            results[str(first)] = r
            print(f"{'ERR ' if 'error' in r else 'ok  '} {first}: {r.get('error', r.get('class'))}", flush=True)
    out_json.write_text(json.dumps(results, indent=1))


main()
