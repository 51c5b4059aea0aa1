"""Camera calibration from views of a planar board (``fgloc calibrate-camera``): board detection,
OpenCV's pinhole (``cv2.calibrateCamera``) or fisheye (``cv2.fisheye.calibrate``) fit, outlier
views rejected, reprojection RMS per view, a coverage plot and the result as flight.yaml's camera
section.

Outlier views (a corner grid found on the wrong squares, a blurred or partial board) are rejected
by their own reprojection RMS: a view worse than ``outlier_factor`` times the median of the views
and above ``floor_px`` is dropped and the fit repeated, until none is or too few views are left.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from fgloc.base.atomic import atomic_write_bytes
from fgloc.base.errors import CalibrationError
from fgloc.base.flight.io import camera_to_dict
from fgloc.base.flight.types import CameraConfig
from fgloc.base.geometry.camera import Camera, LensModel
from vision.ellipse import DetectorConfig, Preset, detect_ellipses, pair_rings

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


class BoardKind(str, Enum):
    CHESSBOARD = "chessboard"  # inner corners per row x per column, square size
    CIRCLES = "circles"  # symmetric circle grid, centre spacing
    ACIRCLES = "acircles"  # OpenCV's asymmetric circle grid, spacing of the diagonal pitch
    RINGS = "rings"  # symmetric grid of rings (black annuli), centre spacing; found by fgloc's ellipse detector


@dataclass(frozen=True)
class BoardSpec:
    kind: BoardKind
    columns: int
    rows: int
    spacing: float  # m
    ratio: float = 0.5  # rings: inner / outer diameter

    def object_points(self) -> np.ndarray:
        """(rows*columns, 3) float32 board points in OpenCV's detection order."""
        j, i = np.meshgrid(np.arange(self.columns), np.arange(self.rows))
        if self.kind is BoardKind.ACIRCLES:
            x, y = (2 * j + i % 2) * self.spacing, i * self.spacing
        else:
            x, y = j * self.spacing, i * self.spacing
        return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]).astype(np.float32)


def parse_board(text: str) -> BoardSpec:
    """``KIND:COLUMNSxROWS:SPACING``, e.g. ``chessboard:9x6:0.03`` (inner corners, metres); a ring
    grid may add its rings' inner / outer diameter ratio (``rings:7x5:0.04:0.5``, default 0.5)."""
    try:
        kind, grid, spacing, *rest = text.split(":")
        columns, rows = (int(n) for n in grid.lower().split("x"))
        board = BoardSpec(BoardKind(kind.lower()), columns, rows, float(spacing))
        if rest:
            if board.kind is not BoardKind.RINGS or len(rest) != 1:
                raise ValueError
            board = BoardSpec(board.kind, columns, rows, board.spacing, float(rest[0]))
    except ValueError:
        raise CalibrationError(f"board {text!r} is not KIND:COLUMNSxROWS:SPACING with KIND one of {[k.value for k in BoardKind]} "
                               "(e.g. chessboard:9x6:0.03: inner corners per row x per column, square size in m; "
                               "rings:7x5:0.04:0.5 with the rings' inner / outer diameter ratio)") from None
    if board.columns < 2 or board.rows < 2 or not board.spacing > 0:
        raise CalibrationError(f"board {text!r}: at least 2x2 points and a positive spacing are needed")
    if not 0.05 < board.ratio < 0.95:
        raise CalibrationError(f"board {text!r}: the rings' inner / outer diameter ratio must lie in (0.05, 0.95)")
    return board


def iter_images(source: Path, step: int = 1) -> Iterator[tuple[str, np.ndarray]]:
    """(name, grey image) of every image of a folder (sorted) or every ``step``-th frame of a video."""
    source = Path(source)
    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise CalibrationError(f"{source} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        for path in files[::step]:
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise CalibrationError(f"{path} cannot be read as an image")
            yield path.name, image
        return
    if not source.is_file():
        raise CalibrationError(f"{source} is neither an image folder nor a video file")
    capture = cv2.VideoCapture(str(source))
    if not capture.isOpened():
        raise CalibrationError(f"{source} cannot be opened as a video")
    index = 0
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            if index % step == 0:
                yield f"frame_{index:06d}", cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            index += 1
    finally:
        capture.release()


def detect(gray: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """(N, 2) float32 board points found in the image, in :meth:`BoardSpec.object_points` order, or None."""
    size = (board.columns, board.rows)
    if board.kind is BoardKind.CHESSBOARD:
        # The sector-based detector finds boards reliably (blur, distortion); the saddle-point
        # refinement then locates each corner several times more precisely than its own estimate.
        found, corners = cv2.findChessboardCornersSB(gray, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            found, corners = cv2.findChessboardCorners(gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not found:
                return None
        grid = corners.reshape(board.rows, board.columns, 2)
        spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(), np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
        half = int(np.clip(spacing / 4.0, 2, 11))
        corners = cv2.cornerSubPix(gray, np.ascontiguousarray(corners, np.float32), (half, half), (-1, -1),
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-4))
    elif board.kind is BoardKind.RINGS:
        return _ring_grid(gray, board)
    else:
        flags = cv2.CALIB_CB_SYMMETRIC_GRID if board.kind is BoardKind.CIRCLES else cv2.CALIB_CB_ASYMMETRIC_GRID
        found, corners = cv2.findCirclesGrid(gray, size, flags=flags)
        if not found:
            return None
    return np.asarray(corners, np.float32).reshape(-1, 2)


def _ring_grid(gray: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """A ring grid's centres (N, 2) in object-point order, or None. Each ring is an outer and an
    inner ellipse of fgloc's detector (vision.ellipse, paired by polarity), fitted in the raw image.
    An ellipse's centre lies off the image of the circle's centre by an amount that grows with the
    circle's radius squared (to first order), so the two are extrapolated to radius zero:
    ``c = c_in - (c_out - c_in) rho^2 / (1 - rho^2)`` with ``rho`` the inner / outer ratio. On the
    rendered boards of tests/test_calibration.py this brings the centres from 0.1-0.2 px (outer
    ellipse) to 0.02-0.03 px RMS of the truth; the pole of the vanishing line of the two conics'
    pencil, exact for exact conics, was 8-14 px off on the same fits (too sensitive to them)."""
    pairs = pair_rings(detect_ellipses(gray, config=DetectorConfig.preset(Preset.GENERAL)))
    if len(pairs) != board.columns * board.rows:
        return None
    outer = np.array([p.outer.center for p in pairs])
    inner = np.array([p.inner.center for p in pairs])
    rho2 = board.ratio**2
    centres = inner - (outer - inner) * (rho2 / (1.0 - rho2))
    ordered = _order_grid(centres, board.columns, board.rows)
    return None if ordered is None else ordered.astype(np.float32)


def _order_grid(points: np.ndarray, columns: int, rows: int) -> np.ndarray | None:
    """``points`` (columns*rows, 2) of a symmetric grid seen from its front, ordered row by row as
    the board's object points (OpenCV's order): the hull's four corners, taken clockwise on screen,
    give a homography from grid indices for each of the four rotations; the rotation whose grid
    lands on the points (each used once, within a third of a spacing) wins, ties (a square grid's
    or a 180 deg turn's) going to the one starting nearest the image's top left."""
    if len(points) != columns * rows:
        return None
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2)
    perimeter = cv2.arcLength(hull.reshape(-1, 1, 2), True)
    quad = None
    for fraction in np.linspace(0.01, 0.2, 40):
        approx = cv2.approxPolyDP(hull.reshape(-1, 1, 2), fraction * perimeter, True).reshape(-1, 2)
        if len(approx) == 4:
            quad = approx.astype(float)
            break
    if quad is None:
        return None
    centre = quad.mean(axis=0)
    quad = quad[np.argsort(np.arctan2(quad[:, 1] - centre[1], quad[:, 0] - centre[0]))]  # clockwise on screen (v down)
    j, i = np.meshgrid(np.arange(columns), np.arange(rows))
    grid = np.column_stack([j.ravel(), i.ravel()]).astype(np.float32)
    corners = np.array([[0, 0], [columns - 1, 0], [columns - 1, rows - 1], [0, rows - 1]], np.float32)
    best = None
    for shift in range(4):
        image_corners = np.roll(quad, -shift, axis=0).astype(np.float32)
        H = cv2.getPerspectiveTransform(corners, image_corners)
        predicted = cv2.perspectiveTransform(grid.reshape(-1, 1, 2), H).reshape(-1, 2)
        distance = np.linalg.norm(predicted[:, None, :] - points[None, :, :], axis=2)
        match = np.argmin(distance, axis=1)
        spacing = np.median(np.linalg.norm(np.diff(predicted.reshape(rows, columns, 2), axis=1), axis=2))
        error = distance[np.arange(len(grid)), match]
        if len(set(match.tolist())) != len(grid) or error.max() > spacing / 3.0:
            continue
        key = (round(float(error.mean()), 3), float(np.sum(image_corners[0])))
        if best is None or key < best[0]:
            best = (key, points[match])
    return None if best is None else best[1]


@dataclass(frozen=True)
class ViewFit:
    """A view's reprojection RMS (px) under the final model, and whether the fit used it."""

    name: str
    rms: float
    kept: bool


@dataclass(frozen=True)
class CameraCalibration:
    model: LensModel
    K: np.ndarray
    distortion: np.ndarray
    width: int
    height: int
    rms: float  # px, over the kept views' points
    views: tuple[ViewFit, ...]
    corners: tuple[np.ndarray, ...]  # the detected points of every view, for the coverage plot
    board: BoardSpec


def _fit(objects: list[np.ndarray], images: list[np.ndarray], size: tuple[int, int], model: LensModel):
    """Intrinsics, distortion and per-view poses (rvecs, tvecs) of ``model`` fitted to the views."""
    if model is LensModel.FISHEYE_EQUIDISTANT:
        return _fit_fisheye(objects, images, size)
    _, K, D, rvecs, tvecs = cv2.calibrateCamera(objects, images, size, None, None, criteria=_CRITERIA)
    return K, D.ravel()[:5], rvecs, tvecs


def _fit_fisheye(objects: list[np.ndarray], images: list[np.ndarray], size: tuple[int, int]):
    """The equidistant fisheye model of ``cv2.fisheye`` (fx, fy, cx, cy, k1..k4) by bundle
    adjustment of the reprojection errors (scipy's Levenberg-Marquardt). ``cv2.fisheye.calibrate`` itself fails in OpenCV 5.1's Python binding on valid views
    (its extrinsic initialization rejects them), so only its projection is used. The start is the
    pinhole fit of the same views: near the axis the two models agree."""
    from scipy.optimize import least_squares

    K0, _, rvecs, tvecs = _fit(objects, images, size, LensModel.PINHOLE_RADTAN)
    n = len(objects)
    x0 = np.concatenate([[K0[0, 0], K0[1, 1], K0[0, 2], K0[1, 2], 0.0, 0.0, 0.0, 0.0],
                         *[np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in zip(rvecs, tvecs)]])
    points = [o.reshape(-1, 1, 3).astype(np.float64) for o in objects]
    targets = [p.reshape(-1, 2).astype(np.float64) for p in images]

    def unpack(x):
        K = np.array([[x[0], 0.0, x[2]], [0.0, x[1], x[3]], [0.0, 0.0, 1.0]])
        return K, x[4:8].copy(), x[8:].reshape(n, 6)

    def residuals(x):
        K, D, poses = unpack(x)
        out = [cv2.fisheye.projectPoints(p, pose[:3].reshape(3, 1), pose[3:].reshape(3, 1), K, D)[0].reshape(-1, 2) - target
               for p, pose, target in zip(points, poses, targets)]
        return np.concatenate(out).ravel()

    # Levenberg-Marquardt (MINPACK) on the dense problem: a few thousand residuals, 8 + 6 n unknowns.
    solution = least_squares(residuals, x0, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12, max_nfev=200 * len(x0))
    if not np.all(np.isfinite(solution.fun)) or solution.x[0] <= 0 or solution.x[1] <= 0:
        raise CalibrationError(f"the fisheye fit failed ({solution.message}): views too few or too similar")
    K, D, poses = unpack(solution.x)
    return K, D, [pose[:3].reshape(3, 1) for pose in poses], [pose[3:].reshape(3, 1) for pose in poses]


def _project(points: np.ndarray, rvec, tvec, K, D, model: LensModel) -> np.ndarray:
    if model is LensModel.FISHEYE_EQUIDISTANT:
        out, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3).astype(np.float64), rvec, tvec, K, D)
    else:
        out, _ = cv2.projectPoints(points, rvec, tvec, K, D)
    return out.reshape(-1, 2)


def calibrate(detections: list[tuple[str, np.ndarray]], board: BoardSpec, size: tuple[int, int], model: LensModel = LensModel.PINHOLE_RADTAN,
              outlier_factor: float = 3.0, floor_px: float = 0.2, min_views: int = 6) -> CameraCalibration:
    """Fit ``model`` to the views in which the board was found (module doc for the outlier rule)."""
    if len(detections) < min_views:
        raise CalibrationError(f"the board was found in {len(detections)} views; at least {min_views} are needed, spread over the image")
    objects = board.object_points()
    kept = np.ones(len(detections), bool)
    while True:
        use = np.flatnonzero(kept)
        K, D, rvecs, tvecs = _fit([objects] * len(use), [detections[k][1] for k in use], size, model)
        # Every view's RMS under this model; the rejected ones get their own pose by PnP.
        rms = np.empty(len(detections))
        for slot, k in enumerate(use):
            rms[k] = np.sqrt(np.mean(np.sum((_project(objects, rvecs[slot], tvecs[slot], K, D, model) - detections[k][1]) ** 2, axis=1)))
        for k in np.flatnonzero(~kept):
            rms[k] = _view_rms_pnp(objects, detections[k][1], K, D, model)
        limit = max(outlier_factor * float(np.median(rms[kept])), floor_px)
        worse = kept & (rms > limit)
        if not worse.any() or kept.sum() - worse.sum() < min_views:
            break
        kept &= ~worse
    total = np.concatenate([[rms[k] ** 2] * len(objects) for k in np.flatnonzero(kept)])
    return CameraCalibration(
        model, K, D, size[0], size[1], float(np.sqrt(np.mean(total))),
        tuple(ViewFit(name, float(r), bool(k)) for (name, _), r, k in zip(detections, rms, kept)),
        tuple(points for _, points in detections), board,
    )


def _view_rms_pnp(objects: np.ndarray, points: np.ndarray, K, D, model: LensModel) -> float:
    if model is LensModel.FISHEYE_EQUIDISTANT:
        undistorted = cv2.fisheye.undistortPoints(points.reshape(-1, 1, 2).astype(np.float64), K, D)
        ok, rvec, tvec = cv2.solvePnP(objects, undistorted, np.eye(3), None)
    else:
        ok, rvec, tvec = cv2.solvePnP(objects, points, K, D)
    if not ok:
        return float("inf")
    return float(np.sqrt(np.mean(np.sum((_project(objects, rvec, tvec, K, D, model) - points) ** 2, axis=1))))


def calibrate_source(source: Path, board: BoardSpec, model: LensModel = LensModel.PINHOLE_RADTAN, step: int = 1) -> CameraCalibration:
    """Detect the board in every image of ``source`` (folder or video) and calibrate."""
    detections, size = [], None
    for name, gray in iter_images(source, step):
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise CalibrationError(f"{name} is {gray.shape[1]}x{gray.shape[0]} px, the first image {size[0]}x{size[1]}: one camera, one size")
        points = detect(gray, board)
        if points is not None:
            detections.append((name, points))
    if size is None:
        raise CalibrationError(f"{source} holds no images")
    return calibrate(detections, board, size, model)


def camera_document(calibration: CameraCalibration, fps: float, readout: float = 0.0) -> dict:
    """camera.yaml: flight.yaml's camera section under ``camera`` (K, distortion, size, fps,
    readout, time_offset; ``model`` when fisheye) and the calibration's evidence under ``calibration``."""
    camera = camera_to_dict(CameraConfig(
        Camera(np.asarray(calibration.K, float), np.asarray(calibration.distortion, float), int(calibration.width),
               int(calibration.height), calibration.model),
        fps=float(fps), readout=float(readout), time_offset=0.0,
    ))
    board = calibration.board
    return {
        "camera": camera,
        "calibration": {
            "board": f"{board.kind.value}:{board.columns}x{board.rows}:{board.spacing:g}" + (f":{board.ratio:g}" if board.kind is BoardKind.RINGS else ""),
            "model": calibration.model.value,
            "rms_px": calibration.rms,
            "views": [{"name": v.name, "rms_px": v.rms, "kept": v.kept} for v in calibration.views],
        },
    }


def coverage_plot(calibration: CameraCalibration, path: Path) -> None:
    """PNG of where the kept views' points fall in the image (gaps there mean extrapolated
    distortion), rejected views crossed, the central 80 % framed; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = calibration.width, calibration.height
    figure, axis = plt.subplots(figsize=(8, 8 * h / w + 0.6))
    for view, points in zip(calibration.views, calibration.corners):
        if view.kept:
            axis.plot(points[:, 0], points[:, 1], ".", markersize=2)
        else:
            axis.plot(points[:, 0], points[:, 1], "x", color="0.6", markersize=3)
    axis.add_patch(plt.Rectangle((0.1 * w, 0.1 * h), 0.8 * w, 0.8 * h, fill=False, linestyle="--", color="k"))
    axis.set_xlim(0, w)
    axis.set_ylim(h, 0)
    axis.set_aspect("equal")
    kept = sum(v.kept for v in calibration.views)
    axis.set_title(f"{calibration.model.value}: {kept} of {len(calibration.views)} views kept, RMS {calibration.rms:.3f} px")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    atomic_write_bytes(path, buffer.getvalue())
