"""OpenCV contrib's trackers (KCF, CSRT, legacy MOSSE) on the tracker benchmark's segments.

Runs in ``.peers/venv`` (opencv-contrib-python-headless cannot share an environment with the
project's opencv-python-headless), so it imports nothing of fgloc. ``bench_tracking.py`` writes the
task (segment folders, frame times, true marker centres and radii in raw pixels) and reads back
the result; the protocol is the same as for our trackers: initialized once on the first frame's
true box on the downscaled video, never re-detected, failure at the first frame whose centre is
farther from the truth than the true outer radius.

    .peers/venv/bin/python benchmarks/peers_tracking.py TASKS.json OUT.json
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

TRACKERS = {
    "kcf": lambda: cv2.TrackerKCF_create(),
    "csrt": lambda: cv2.TrackerCSRT_create(),
    "mosse": lambda: cv2.legacy.TrackerMOSSE_create(),
}


def frames_of(directory: Path, downscale: float) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(directory / "video.mp4"))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        size = (int(round(frame.shape[1] / downscale)), int(round(frame.shape[0] / downscale)))
        frames.append(cv2.resize(frame, size, interpolation=cv2.INTER_AREA))
    capture.release()
    return frames


def run(task: dict) -> dict:
    downscale = float(task["downscale"])
    frames = frames_of(Path(task["directory"]), downscale)
    times = np.asarray(task["times"][: len(frames)], float)
    results = {}
    for name, factory in TRACKERS.items():
        per_marker = {}
        for marker, data in task["markers"].items():
            truth = np.asarray(data["centers"], float)[: len(frames)]
            radii = np.asarray(data["radii"], float)[: len(frames)]
            valid = radii > 0
            start = int(np.flatnonzero(valid)[0])
            side = 2 * radii[start] / downscale
            cx, cy = truth[start] / downscale
            tracker = factory()
            tracker.init(frames[start], (int(round(cx - side / 2)), int(round(cy - side / 2)), int(round(side)), int(round(side))))
            failure, failed, spent = times[-1] - times[start], False, 0.0
            center = truth[start]
            for k in range(start + 1, len(frames)):
                began = time.perf_counter()
                ok, box = tracker.update(frames[k])
                spent += time.perf_counter() - began
                if ok:  # a tracker that reports a miss keeps its last box, like ours below the PSR threshold
                    center = np.array([box[0] + box[2] / 2, box[1] + box[3] / 2]) * downscale
                if not failed and valid[k] and np.hypot(*(center - truth[k])) > radii[k]:
                    failure, failed = times[k] - times[start], True
            per_marker[marker] = {"failure_time": float(failure), "sequence_time": float(times[-1] - times[start]), "fps": (len(frames) - start - 1) / max(spent, 1e-9), "failed": failed}
        results[name] = {
            "failure_time": min(r["failure_time"] for r in per_marker.values()),
            "sequence_time": max(r["sequence_time"] for r in per_marker.values()),
            "fps": float(np.mean([r["fps"] for r in per_marker.values()])),
            "per_marker": per_marker,
        }
    return results


def main() -> None:
    tasks = json.loads(Path(sys.argv[1]).read_text())
    cv2.setNumThreads(2)
    out = {name: run(task) for name, task in tasks.items()}
    out["_opencv"] = cv2.__version__
    Path(sys.argv[2]).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
