"""Peers of the decode and import benchmarks, on the same real capture (procam-chessboard
capture_0: 1280×1024, 10 column + 10 row bits with inverses, white, black).

- numpy: a vectorised decode with OpenCV's rule (white − black > 40, |p − inv| > 5).
- OpenCV element-wise: the same rule with cv2 array functions (cv2 threads as it likes).
- OpenCV GrayCodePattern.decode(): the library's own decoder, timed on a crop (it is slow).
- h5py: writing the same 42 frames, one frame per chunk, gzip 4 + shuffle.
Prints one JSON object per line.
"""
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import h5py
import numpy as np

data = Path(sys.argv[1])
reps = int(os.environ.get("BENCH_REPS", "15"))
files = [data / f"graycode_{i:02d}.png" for i in range(42)]
t = time.perf_counter()
frames = np.stack([cv2.imread(str(f), cv2.IMREAD_UNCHANGED) for f in files])
png_s = time.perf_counter() - t
nf, rows, cols = frames.shape
mpix = rows * cols / 1e6


def median_time(fn, n=reps):
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def numpy_decode():
    f = frames
    w, b = f[40].astype(np.int16), f[41].astype(np.int16)
    lit = (w - b) > 40
    out = []
    for base in (0, 20):
        g = np.zeros((rows, cols), np.uint16)
        ok = lit.copy()
        for k in range(10):
            p, q = f[base + 2 * k].astype(np.int16), f[base + 2 * k + 1].astype(np.int16)
            d = p - q
            g = (g << 1) | (d > 0)
            ok &= np.abs(d) > 5
        x = g.copy()
        for s in (1, 2, 4, 8):
            x ^= x >> s
        out.append((x * ok, ok))
    return out


def opencv_elementwise():
    f = frames
    lit = cv2.compare(cv2.subtract(f[40], f[41]), 40, cv2.CMP_GT)
    out = []
    for base in (0, 20):
        g = np.zeros((rows, cols), np.uint16)
        ok = lit.copy()
        for k in range(10):
            p, q = f[base + 2 * k], f[base + 2 * k + 1]
            bit = cv2.compare(p, q, cv2.CMP_GT)
            ok = cv2.bitwise_and(ok, cv2.compare(cv2.absdiff(p, q), 5, cv2.CMP_GT))
            g = cv2.bitwise_or(cv2.multiply(g, 2), (bit >> 7).astype(np.uint16))
        x = g
        for s in (1, 2, 4, 8):
            x = cv2.bitwise_xor(x, x >> s)
        out.append((cv2.bitwise_and(x, x, mask=ok), ok))
    return out


for name, fn in [("numpy", numpy_decode), ("opencv-elementwise", opencv_elementwise)]:
    fn()
    s = median_time(fn)
    print(json.dumps({"bench": "decode", "impl": name, "threads": cv2.getNumThreads() if "opencv" in name else 1,
                      "seconds": round(s, 6), "mpix_per_s": round(mpix / s, 1)}))

# OpenCV's own decoder on a 256×256 crop (it decodes per pixel and matches two cameras).
gcp = cv2.structured_light.GrayCodePattern.create(1024, 768)
crop = (slice(400, 656), slice(500, 756))
pats = [np.ascontiguousarray(frames[i][crop]) for i in range(40)]
white, black = np.ascontiguousarray(frames[40][crop]), np.ascontiguousarray(frames[41][crop])
t = time.perf_counter()
gcp.decode([pats, pats], blackImages=[black, black], whiteImages=[white, white])
s = time.perf_counter() - t
print(json.dumps({"bench": "decode", "impl": "opencv-GrayCodePattern.decode", "threads": cv2.getNumThreads(),
                  "seconds_per_mpix": round(s / (256 * 256 / 1e6), 4), "mpix_per_s": round(256 * 256 / 1e6 / s, 2)}))

# import peer: h5py writes the same frames with the archive's chunking and filters
with tempfile.TemporaryDirectory() as d:
    p = Path(d) / "peer.h5"
    t = time.perf_counter()
    with h5py.File(p, "w") as f:
        f.create_dataset("frames", data=frames, chunks=(1, rows, cols), compression="gzip", compression_opts=4, shuffle=True)
    write_s = time.perf_counter() - t
print(json.dumps({"bench": "import", "impl": "cv2.imread+h5py", "frames": nf,
                  "png_decode_ms_per_frame": round(1e3 * png_s / nf, 2), "write_ms_per_frame": round(1e3 * write_s / nf, 2),
                  "total_ms_per_frame": round(1e3 * (png_s + write_s) / nf, 2)}))
