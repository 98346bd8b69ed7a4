"""The foot's measurements in motion, checked by an independent reader.

`rangebody demo` bends the phantom's toes 20° (`run deform --pose toes --joint mtp:20`),
measures every step (`run measure --pose toes`) and exports the table
(`phantom_measurements.json`) and the steps' skins (`phantom_toes_steps.pvd`). Here, with
pyvista and numpy only, each step's foot length and ball girth are measured again on the
exported meshes, from the frame and the landmarks the table records (not from our
code): the length as the span along the recorded axis of the skin within the foot band
above the recorded floor, the girth as the perimeter of the convex hull of VTK's cut of
the skin by the vertical plane through metatarsale tibiale and fibulare (the piece VTK's
connectivity finds nearest metatarsale tibiale). Both agree with the table within 0.2 mm
at every step; the changes per step are printed.

Usage: python check_measure.py DEMO_DIR
"""

import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyvista as pv

TOL = 0.2


def hull_perimeter(p):
    """The perimeter of the convex hull of 2-D points (Andrew's monotone chain)."""
    p = np.unique(np.round(p, 9), axis=0)
    p = p[np.lexsort((p[:, 1], p[:, 0]))]

    def chain(pts):
        h = []
        for q in pts:
            while len(h) >= 2:
                o, a = h[-2], h[-1]
                if (a[0] - o[0]) * (q[1] - o[1]) - (a[1] - o[1]) * (q[0] - o[0]) <= 0:
                    h.pop()
                else:
                    break
            h.append(q)
        return h

    lower, upper = chain(p), chain(p[::-1])
    h = np.array(lower[:-1] + upper[:-1])
    return float(np.linalg.norm(np.roll(h, -1, axis=0) - h, axis=1).sum())


def steps_of(pvd):
    """The step meshes a .pvd collection names, in time order."""
    root = ET.parse(pvd).getroot()
    sets = sorted(
        root.iter("DataSet"), key=lambda d: float(d.get("timestep", "0"))
    )
    return [pv.read(pvd.parent / d.get("file")) for d in sets]


def main(demo):
    demo = Path(demo)
    table = json.loads((demo / "phantom_measurements.json").read_text())
    band = table["parameters"]["foot_band"]
    rows = [r for r in table["rows"] if r["state"] == "toes"]
    rest = [r for r in table["rows"] if r["state"] == "rest"][0]
    meshes = steps_of(demo / "phantom_toes_steps.pvd")
    assert len(meshes) == len(rows) > 1, (len(meshes), len(rows))
    worst = 0.0
    print("step  length (ours, table, change)      ball girth (ours, table, change)")
    for k, (row, mesh) in enumerate(zip(rows, meshes)):
        f = row["frame"]
        o, axis, up = (np.array(f[n]) for n in ("origin", "axis", "up"))
        p = np.asarray(mesh.points, dtype=float)
        z = (p - o) @ up
        x = (p - o) @ axis
        foot = z <= band
        length = x[foot].max() - x[foot].min()
        mt1 = np.array(row["landmarks"]["metatarsale_tibiale"])
        mt5 = np.array(row["landmarks"]["metatarsale_fibulare"])
        along = (mt5 - mt1) - ((mt5 - mt1) @ up) * up
        along /= np.linalg.norm(along)
        normal = np.cross(along, up)
        cut = mesh.slice(normal=normal, origin=mt1)
        piece = cut.connectivity(extraction_mode="closest", closest_point=mt1)
        q = np.asarray(piece.points, dtype=float) - mt1
        girth = hull_perimeter(np.c_[q @ along, q @ up])
        dl = length - row["foot_length_mm"]
        dg = girth - row["ball_girth_mm"]
        worst = max(worst, abs(dl), abs(dg))
        print(
            f"{k:4d}  {length:8.3f} {row['foot_length_mm']:8.3f} {length - rows[0]['foot_length_mm']:+7.2f}"
            f"      {girth:8.3f} {row['ball_girth_mm']:8.3f} {girth - rows[0]['ball_girth_mm']:+7.2f}"
        )
        assert abs(dl) <= TOL, f"step {k}: foot length {length:.3f} here, {row['foot_length_mm']:.3f} in the table"
        assert abs(dg) <= TOL, f"step {k}: ball girth {girth:.3f} here, {row['ball_girth_mm']:.3f} in the table"
    for n in ("foot_length_mm", "ball_girth_mm", "instep_girth_mm"):
        assert abs(rows[0][n] - rest[n]) < 1e-9, f"step 0 of toes is not the rest shape: {n}"
    print(f"check_measure: {len(rows)} steps agree within {worst:.3f} mm (≤ {TOL} mm)")


if __name__ == "__main__":
    main(sys.argv[1])
