"""The Snakemake workflow (workflows/Snakefile) on workflows/ci.yaml: two simulated subjects and
the real chessboard captures twice (calibrated from themselves as reference captures, and from
their OpenCV file): it runs each subject's stages with --cores 2, writes its exports and a log
per rule; a second run does nothing; changing one subject's fuse voxel size reruns that
subject's fuse and the stages after it, and nothing else. Every archive verifies against its
provenance afterwards. The data folder is ../shared/data, or $RANGEBODY_DATA.

Usage: python tests/python/check_workflow.py   (from any folder; needs snakemake and h5py,
and target/release/rangebody built)
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import yaml

ROOT = Path(__file__).resolve().parents[2]
SNAKEFILE = ROOT / "workflows" / "Snakefile"
CONFIG = ROOT / "workflows" / "ci.yaml"
RB = ROOT / "target" / "release" / "rangebody"
STAGES = ["simulate", "decode", "triangulate", "fuse", "skin", "fit", "deform"]

cfg = yaml.safe_load(CONFIG.read_text())
out = ROOT / cfg["out"]
subjects = list(cfg["subjects"])
data = os.environ.get("RANGEBODY_DATA")
if data:  # the captures' folders where the data is
    text = CONFIG.read_text().replace("../shared/data", data)
    CONFIG = out.parent / "ci.yaml"
    out.parent.mkdir(parents=True, exist_ok=True)
    CONFIG.write_text(text)
    cfg = yaml.safe_load(text)


def stages_of(s):
    """A subject's stages, as the Snakefile's stages_of()."""
    c = cfg["subjects"][s] or {}
    if "captures" in c or "reference" in c:
        return ["import"] + c.get("stages", [])
    return c.get("stages", STAGES)


def snakemake(configfile, *extra):
    cmd = [sys.executable, "-m", "snakemake", "-s", str(SNAKEFILE), "--configfile",
           str(configfile), "--cores", "2", *extra]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout[-4000:], r.stderr[-8000:], sep="\n")
        raise SystemExit(f"FAIL snakemake {' '.join(extra)}: exit {r.returncode}")
    return r.stdout + r.stderr


def stamps():
    return {(s, st): (out / s / "done" / f"{st}.json").stat().st_mtime_ns
            for s in subjects for st in stages_of(s)}


def verify(s):
    r = subprocess.run([str(RB), "verify", str(out / s / "archive.h5")],
                       capture_output=True, text=True)
    assert r.returncode == 0, f"{s}: {r.stdout}{r.stderr}"


failed = 0


def check(name, ok, detail=""):
    global failed
    print(("ok   " if ok else "FAIL ") + name + ("" if ok else f": {detail}"))
    failed += 0 if ok else 1


shutil.rmtree(out, ignore_errors=True)
shutil.rmtree(ROOT / ".snakemake", ignore_errors=True)

# 1. the whole pipeline for three subjects
log = snakemake(CONFIG)
first = stamps()
check(f"the workflow made {len(first)} stamps for {len(subjects)} subjects",
      len(first) == sum(len(stages_of(s)) for s in subjects))
for s in subjects:
    verify(s)
    with h5py.File(out / s / "archive.h5", "r") as f:
        if stages_of(s)[-1] == "deform":
            check(f"{s}: archive holds /poses/bend and verifies", "poses/bend" in f)
        else:
            n = len(f["range/station0"])
            want = len((cfg["subjects"][s].get("captures") or cfg["subjects"][s].get("reference"))["station0"])
            check(f"{s}: the real captures' {want} range images, verified", n == want, n)
    for st in stages_of(s):
        lg = out / s / "logs" / f"{st}.log"
        check(f"{s}: {st} logged", lg.exists() and (st in ("import", "simulate") or "INFO" in lg.read_text()),
              lg.read_text()[-300:] if lg.exists() else "no log")
    for file in (cfg["subjects"][s] or {}).get("export", {}):
        f = out / s / "exports" / file
        check(f"{s}: exported {file}", f.exists() and f.stat().st_size > 1000)
with h5py.File(out / "board" / "archive.h5", "r") as f:
    check("board: calibrated from its reference captures", "calibrate" in f["provenance"])

# 2. a second run does nothing
log = snakemake(CONFIG)
check("a second run: nothing to be done", "Nothing to be done" in log, log[-500:])
check("a second run touched no stamp", stamps() == first)

# 3. one subject's fuse voxel size changed: that subject's fuse and later stages rerun
changed = yaml.safe_load(CONFIG.read_text())
changed["subjects"]["b"]["fuse"] = {"voxel": 2.5}
changed_path = out / "ci-changed.yaml"
changed_path.write_text(yaml.safe_dump(changed))
dry = snakemake(changed_path, "--dry-run")
table = dry[dry.index("Job stats:"):].splitlines()[3:]
planned = {}
for line in table:
    parts = line.split()
    if len(parts) != 2 or not parts[1].isdigit() or parts[0] == "total":
        break
    planned[parts[0]] = int(parts[1])
check("the dry run plans one fuse, skin, fit and deform",
      planned == {"fuse": 1, "skin": 1, "fit": 1, "deform": 1, "all": 1}, planned)
snakemake(changed_path)
after = stamps()
rerun = sorted(k for k in first if after[k] != first[k])
want = sorted(("b", st) for st in ["fuse", "skin", "fit", "deform"])
check("only b's fuse, skin, fit and deform reran", rerun == want, f"reran {rerun}")
with h5py.File(out / "b" / "archive.h5", "r") as f:
    voxel = float(f["fusion/voxel"][()].ravel()[0]) if f["fusion/voxel"].shape else float(f["fusion/voxel"][()])
    check("b is fused at 2.5 mm now", voxel == 2.5, voxel)
for s in subjects:
    verify(s)
check("every archive verifies (nothing stale, nothing tampered)", True)
log = snakemake(changed_path)
check("then nothing to be done again", "Nothing to be done" in log, log[-500:])

print(f"{'passed' if failed == 0 else f'{failed} failed'}")
sys.exit(1 if failed else 0)
