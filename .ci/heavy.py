#!/usr/bin/env python3
"""CI's heavy cases: every ignored test of the workspace (what `cargo test --release
--workspace -- --ignored` runs), each in a process of its own, two at a time, the longest
first.

Why: cargo runs the test binaries one after another, and a binary whose one heavy test is
running leaves the other core idle (the VHF fit, the full-size rig, the measured bend); most
of these tests spend their time in command-line stages that use one core at a time. Two at a
time, longest first, both cores work until the last test. Each test runs as cargo would run
it (its package's folder as the working folder, the test harness on one thread) with its
output in target/ci-heavy/NAME.log, printed when it fails. Ends with a table of each test's
seconds; exits non-zero when any failed.

Usage: .ci/heavy.py [--list] [--only=SUBSTRING ...]   (after `cargo test --release --workspace`;
--list: the tests in the order they start, nothing run; --only: the tests whose names hold one)
"""
import json
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

# seconds each took in a full run (the order only; a test not named here counts 100 s): CI's
# run of 1853d61 (the family's simulated halves since about 140 s less each, the VHF phantom
# read from target/phantom-cache). The VHF range images' test, hinted at 190 s, ran last and
# alone for 235 s while the other core idled
HINTS = {
    "family_through_the_simulated_capture_warps_0_to_2": 720,
    "family_through_the_simulated_capture_warps_3_to_5": 700,
    "family_through_the_command_line_warps_0_to_2": 450,
    "family_through_the_command_line_warps_3_to_5": 470,
    "vhf_phantom_eight_range_images_against_the_true_skin": 430,
    "the_phantom_through_the_pipeline_and_bent": 120,
    "simulated_rig_calibrates_from_its_reference_captures": 110,
    "foot_shaped_subject_gets_a_smooth_skin": 85,
    "a_subject_that_is_not_the_template": 30,
    "phantom_tissue_at_the_priors_places": 5,
}

root = Path(__file__).resolve().parent.parent
out = root / "target" / "ci-heavy"
out.mkdir(parents=True, exist_ok=True)
msgs = subprocess.run(
    ["cargo", "test", "--release", "--workspace", "--no-run", "--message-format=json"],
    cwd=root, capture_output=True, text=True, check=True,
).stdout
exes = []
for line in msgs.splitlines():
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["profile"]["test"]:
        exes.append((m["executable"], Path(m["manifest_path"]).parent))
jobs = []
for exe, pkg in exes:
    listed = subprocess.run([exe, "--list", "--ignored", "--format=terse"], cwd=pkg,
                            capture_output=True, text=True, check=True).stdout
    for line in listed.splitlines():
        if line.endswith(": test"):
            name = line[: -len(": test")]
            hint = HINTS.get(name, 100)
            jobs.append((hint, exe, pkg, name))
only = [a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--only=")]
if only:
    jobs = [j for j in jobs if any(o in j[3] for o in only)]
jobs.sort(key=lambda j: -j[0])
print(f"heavy: {len(jobs)} tests, two at a time", flush=True)
if "--list" in sys.argv[1:]:
    for hint, exe, pkg, name in jobs:
        print(f"heavy:   {Path(exe).name}::{name} (about {hint} s)")
    sys.exit(0)
lock = threading.Lock()
results = []


def run(job):
    _, exe, pkg, name = job
    label = f"{Path(exe).name.rsplit('-', 1)[0]}::{name}"
    log = out / (label.replace("::", "__") + ".log")
    t0 = time.time()
    with open(log, "w") as f:
        rc = subprocess.run([exe, "--ignored", "--exact", name, "--test-threads=1", "--nocapture"],
                            cwd=pkg, stdout=f, stderr=subprocess.STDOUT).returncode
    dt = time.time() - t0
    with lock:
        results.append((label, dt, rc))
        print(f"heavy: {label} {'ok' if rc == 0 else 'FAILED'} in {dt:.0f} s", flush=True)
        if rc != 0:
            print(log.read_text()[-20000:], flush=True)
    return rc


with ThreadPoolExecutor(max_workers=2) as pool:
    codes = list(pool.map(run, jobs))
print("heavy: the tests' seconds")
for label, dt, rc in sorted(results, key=lambda r: -r[1]):
    print(f"heavy:   {label:<72} {dt:6.0f} s{'' if rc == 0 else '  FAILED'}")
failed = [r[0] for r in results if r[2] != 0]
if failed:
    print("heavy: failed: " + ", ".join(failed), file=sys.stderr)
    sys.exit(1)
