"""Tiny rendered flight directories for the vision tests: a short simulated flight, a few frames
rendered by fgloc.sim.render into images/ (frames.csv names them) and their truth conics."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from fgloc.base.flight import CONIC_COLUMNS, FRAMES_CSV
from fgloc.sim import simulate, write_simulation_files
from fgloc.sim.render import Scene, render_frame


def render_sequence(directory: Path, scenario: str = "flight2", seed: int = 7, start: float = 5.0, count: int = 20, duration: float = 12.0) -> Path:
    """Simulate ``duration`` s of ``scenario`` and render ``count`` consecutive frames from
    ``start`` s into ``directory`` (images/, frames.csv with file names, truth_conics.csv of the
    rendered rings)."""
    directory.mkdir(parents=True, exist_ok=True)
    simulation = simulate(scenario, seed=seed, duration=duration)
    write_simulation_files(simulation, directory)
    frames = simulation.flight.frames
    first = int(np.searchsorted(frames.t, start))
    rows = range(first, first + count)
    scene = Scene.from_seed(seed)
    (directory / "images").mkdir(exist_ok=True)
    names, truth = [], []
    for row in rows:
        t = float(frames.t[row])
        rendered = render_frame(simulation.world, scene, t)
        name = f"{int(frames.frame[row]):06d}.png"
        cv2.imwrite(str(directory / "images" / name), rendered.image)
        names.append(name)
        for ring in rendered.rings:
            C = ring.conic / np.linalg.norm(ring.conic)
            truth.append([t, int(frames.frame[row]), ring.marker, ring.ring.value, C[0, 0], C[0, 1], C[1, 1], C[0, 2], C[1, 2], C[2, 2], ring.score])
    pd.DataFrame({"frame": frames.frame[list(rows)], "t": frames.t[list(rows)], "file": names}).to_csv(directory / FRAMES_CSV, index=False, float_format="%.17g")
    pd.DataFrame(truth, columns=["t", "frame", "marker", "ring", *CONIC_COLUMNS, "score"]).to_csv(directory / "truth_conics.csv", index=False, float_format="%.17g")
    (directory / "conics.csv").unlink(missing_ok=True)  # the simulator's conic-level measurements
    return directory


def images_to_video(directory: Path, out: Path) -> Path:
    """A copy of a rendered sequence with its images in ``out/video.mp4`` (grey mp4v, the
    renderer's codec) instead of images/, and frames.csv without the file column."""
    import shutil

    shutil.copytree(directory, out)
    frames = pd.read_csv(out / FRAMES_CSV)
    first = cv2.imread(str(out / "images" / frames.file[0]), cv2.IMREAD_GRAYSCALE)
    writer = cv2.VideoWriter(str(out / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (first.shape[1], first.shape[0]), False)
    for name in frames.file:
        writer.write(cv2.imread(str(out / "images" / name), cv2.IMREAD_GRAYSCALE))
    writer.release()
    shutil.rmtree(out / "images")
    frames.drop(columns="file").to_csv(out / FRAMES_CSV, index=False, float_format="%.17g")
    return out


def decoded_gray_frames(path: Path | str) -> list[np.ndarray]:
    """Every frame of a video file as OpenCV decodes it, in grey."""
    capture = cv2.VideoCapture(str(path))
    decoded = []
    while True:
        ok, image = capture.read()
        if not ok:
            break
        decoded.append(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    capture.release()
    return decoded
