"""OpenCV contrib's ellipse detectors on the patch set of bench_ellipse.py (run by ``make peers``).

With ``--data DIR`` also on the real photographs ``DIR/images/*.png``. Runs in ``.peers/venv`` (numpy + opencv-contrib-python-headless, which cannot share an environment
with the project's opencv-python-headless), so it imports nothing of fgloc: it writes each
detector's conics and times per image to ``.peers/ellipse_peer_detections.npz``; bench_ellipse.py
``--score-peers`` scores them with the same metrics and merges them into the results JSON.

Detectors, default parameters: ``cv2.ximgproc.EdgeDrawing`` (detectEdges + detectEllipses, rows
``x, y, r, a, b, angle_deg``: circles have ``r > 0``, ellipses semi-axes ``a`` along the angle and
``b``) and ``cv2.ximgproc.findEllipses`` (rows ``x, y, a, b, score, angle_rad``; checked on drawn
ellipses of known parameters).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PATCHSET = ROOT / ".peers" / "ellipse_patchset.npz"
OUT = ROOT / ".peers" / "ellipse_peer_detections.npz"


def conic(cx: float, cy: float, a: float, b: float, angle: float) -> np.ndarray:
    """Conic matrix of an ellipse (centre, semi-axes, angle of axis ``a`` in rad)."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s], [s, c]])
    A = R @ np.diag([1.0 / a**2, 1.0 / b**2]) @ R.T
    centre = np.array([cx, cy])
    C = np.zeros((3, 3))
    C[:2, :2] = A
    C[:2, 2] = C[2, :2] = -A @ centre
    C[2, 2] = centre @ A @ centre - 1.0
    return C / np.linalg.norm(C)


def edge_drawing(gray: np.ndarray) -> list[np.ndarray]:
    ed = cv2.ximgproc.createEdgeDrawing()
    ed.detectEdges(gray)
    found = ed.detectEllipses()
    out = []
    for x, y, r, a, b, angle in ([] if found is None else found.reshape(-1, 6)):
        ax, bx = (r, r) if r > 0 else (a, b)
        if ax > 0 and bx > 0:
            out.append(conic(x, y, ax, bx, np.deg2rad(angle)))
    return out


def find_ellipses(gray: np.ndarray) -> list[np.ndarray]:
    found = cv2.ximgproc.findEllipses(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))
    out = []
    for x, y, a, b, _score, angle in ([] if found is None else found.reshape(-1, 6)):
        if a > 0 and b > 0:
            out.append(conic(x, y, a, b, angle))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="also the real photographs DIR/images/*.png (bench_ellipse.py --data)")
    args = parser.parse_args()
    data = np.load(PATCHSET)
    images = {key: (lambda key=key: data[key]) for key in sorted(k for k in data.files if k.endswith("/image"))}
    if args.data is not None:  # read in place (in bench_ellipse.py's order: sorted by name)
        for k, path in enumerate(sorted((args.data / "images").glob("*.png"))):
            images[f"real_photographs/{k:04d}/image"] = lambda path=path: cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    results = {}
    for name, detector in (("edge_drawing", edge_drawing), ("find_ellipses", find_ellipses)):
        for key, read in images.items():
            gray = read()
            start, start_cpu = time.perf_counter(), time.process_time()
            conics = detector(gray)
            times = (time.perf_counter() - start, time.process_time() - start_cpu)
            stem = key[: -len("/image")]
            results[f"{name}/{stem}/conics"] = np.array(conics).reshape(-1, 3, 3)
            results[f"{name}/{stem}/time"] = np.array(times)
        print(f"{name}: {len(images)} images")
    np.savez_compressed(OUT, **results)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
