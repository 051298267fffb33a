"""OpenCV on the frames `cargo bench -p sonotree-skills --bench trackers` used
(seed 002 trackers, 512x512 simulated femoral frames), single-threaded, for the
side-by-side table in BENCHMARKS.md.

Needs: pip install opencv-python-headless numpy
Usage: python3 bench/cv_same_frames.py [FRAME_DIR]   (default: target/bench-frames)

Times, in ms per frame:
- matchTemplate TM_CCORR_NORMED (eq. 8) of the 64x64 template over the whole
  512x512 B-mode frame (Rust: ncc_full_frame/512x512_t64);
- the same over the template tracker's search window with the 96x96 template,
  plus minMaxLoc (Rust: template_tracker/512x512_t96_r80, which also ranks 5
  candidates and runs Algorithm 1);
- cvtColor BGR2HSV + inRange over both red bands + connectedComponentsWithStats
  (Rust: doppler_mask_components/512x512).
Also checks that OpenCV agrees with the Rust results on these frames: the
red mask pixel for pixel, and the best full-frame match.
"""
import glob
import os
import sys
import time

import cv2
import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
d = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "..", "target", "bench-frames")
if not os.path.exists(os.path.join(d, "meta.txt")):
    sys.exit(f"no frames in {d}: run `cargo bench -p sonotree-skills --bench trackers` first")

cv2.setNumThreads(1)
meta = {}
for line in open(os.path.join(d, "meta.txt")):
    k, *v = line.split()
    meta[k] = [float(x) for x in v]

bmode = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in sorted(glob.glob(os.path.join(d, "bmode_*.pgm")))]
# PPM holds RGB; imread returns BGR, hence COLOR_BGR2HSV below.
doppler = [cv2.imread(p, cv2.IMREAD_COLOR) for p in sorted(glob.glob(os.path.join(d, "doppler_*.ppm")))]
t64 = cv2.imread(os.path.join(d, "template_64.pgm"), cv2.IMREAD_GRAYSCALE)
t96 = cv2.imread(os.path.join(d, "template_96.pgm"), cv2.IMREAD_GRAYSCALE)
wx, wy, ww, wh = (int(v) for v in meta["window_96"])


def per_frame_ms(fn, frames, n=400):
    for i in range(20):
        fn(frames[i % len(frames)])
    t0 = time.perf_counter()
    for i in range(n):
        fn(frames[i % len(frames)])
    return (time.perf_counter() - t0) / n * 1e3


def full(img):
    return cv2.matchTemplate(img, t64, cv2.TM_CCORR_NORMED)


def window(img):
    c = cv2.matchTemplate(img[wy : wy + wh, wx : wx + ww], t96, cv2.TM_CCORR_NORMED)
    return cv2.minMaxLoc(c)


def red(bgr):
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    return cv2.inRange(hsv, (0, 50, 20), (10, 255, 255)) | cv2.inRange(hsv, (170, 50, 20), (180, 255, 255))


def doppler_cc(bgr):
    return cv2.connectedComponentsWithStats(red(bgr), connectivity=8)


print(f"OpenCV {cv2.__version__}, 1 thread, frames from {os.path.normpath(d)}")
print(f"matchTemplate TM_CCORR_NORMED 512x512 / 64x64 (full frame): {per_frame_ms(full, bmode):.3f} ms per frame")
print(f"matchTemplate TM_CCORR_NORMED {ww}x{wh} window / 96x96 + minMaxLoc: {per_frame_ms(window, bmode):.3f} ms per frame")
print(f"BGR2HSV + inRange x2 + connectedComponentsWithStats 512x512: {per_frame_ms(doppler_cc, doppler):.3f} ms per frame")

# Agreement with the Rust results on the same frames.
mask_rust = cv2.imread(os.path.join(d, "mask_rust_0.pgm"), cv2.IMREAD_GRAYSCALE)
diff = int(np.count_nonzero(mask_rust != red(doppler[0])))
n_red = int(np.count_nonzero(mask_rust))
print(f"red mask: {diff} of {mask_rust.size} pixels differ from OpenCV ({n_red} red pixels)")
_, best, _, loc = cv2.minMaxLoc(full(bmode[0]))
if "rust_full_best" in meta:
    rx, ry, rs = meta["rust_full_best"]
    print(f"best full-frame match: OpenCV {loc} score {best:.6f}; Rust ({rx:.0f}, {ry:.0f}) score {rs:.6f}")
