"""`fgloc calibrate-camera` on rendered boards with known intrinsics (pinhole and fisheye, views
spread over the image, blur and noise): intrinsics within 0.3 % of the focal length, projection
within 1 px of the true camera's over the central 80 %, an outlier view rejected, camera.yaml
readable as flight.yaml's camera section; Kalibr camchain import; typed errors. Full-size figures:
benchmarks/bench_calibration.py."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from fgloc.app.cli import app
from fgloc.base.errors import CalibrationError
from fgloc.base.flight import camera_from_dict
from fgloc.base.geometry.camera import LensModel
from fgloc.sim.boards import BoardRenderer, Chessboard, CircleGrid, TrueCamera, spread_poses
from vision.calibration import parse_board

W, H = 480, 270
BOARD = Chessboard(9, 6, 0.03)


def true_camera(model: LensModel) -> TrueCamera:
    if model is LensModel.PINHOLE_RADTAN:
        f = 0.5 * W / np.tan(np.radians(45.0))
        return TrueCamera(model, np.array([[f, 0, W / 2 + 5.3], [0, f * 1.001, H / 2 - 3.1], [0, 0, 1]]),
                          np.array([-0.25, 0.07, 0.0004, -0.0003, -0.008]), W, H)
    f = W / np.radians(118.0)  # equidistant: a GoPro-like 118 deg horizontal field of view
    return TrueCamera(model, np.array([[f, 0, W / 2 + 5.3], [0, f * 1.001, H / 2 - 3.1], [0, 0, 1]]), np.array([0.05, -0.02, 0.004, -0.001]), W, H)


def projection_error(truth: TrueCamera, K: np.ndarray, D: np.ndarray) -> float:
    """Largest distance (px) between the true and the calibrated camera's image of the same rays,
    over the central 80 % of the image."""
    u, v = np.meshgrid(np.linspace(0.1 * W, 0.9 * W, 33), np.linspace(0.1 * H, 0.9 * H, 33))
    pixels = np.column_stack([u.ravel(), v.ravel()])
    rays = truth.rays(pixels)
    estimate = TrueCamera(truth.model, K, D, W, H).project(np.column_stack([rays, np.ones(len(rays))]))
    return float(np.linalg.norm(estimate - pixels, axis=1).max())


@pytest.mark.parametrize("model", [LensModel.PINHOLE_RADTAN, LensModel.FISHEYE_EQUIDISTANT])
def test_calibration_recovers_known_intrinsics_and_rejects_an_outlier_view(model, tmp_path):
    truth = true_camera(model)
    rng = np.random.default_rng(7)
    renderer = BoardRenderer(truth)
    folder = tmp_path / "boards"
    folder.mkdir()
    for k, (R, t) in enumerate(spread_poses(truth, BOARD, 14, rng, fill=0.4, max_tilt_deg=50.0)):
        cv2.imwrite(str(folder / f"view_{k:02d}.png"), renderer.render(BOARD, R, t, blur=0.8, noise=2.0, rng=rng))
    # A view taken after the zoom or focus changed: the board is found, but fits no common camera.
    other = TrueCamera(truth.model, truth.K @ np.diag([1.15, 1.15, 1.0]), truth.distortion * 2.0, W, H)
    R, t = spread_poses(other, BOARD, 1, rng, fill=0.4)[0]
    cv2.imwrite(str(folder / "view_zoomed.png"), BoardRenderer(other).render(BOARD, R, t, blur=0.8, noise=2.0, rng=rng))

    out = tmp_path / "camera.yaml"
    result = CliRunner().invoke(app, ["calibrate-camera", str(folder), "--board", "chessboard:9x6:0.03", "--model", model.value, "--out", str(out)])
    assert result.exit_code == 0, result.output
    document = yaml.safe_load(out.read_text())
    K, D = np.array(document["camera"]["K"]), np.array(document["camera"]["distortion"])
    f = truth.K[0, 0]
    assert np.abs([K[0, 0] - truth.K[0, 0], K[1, 1] - truth.K[1, 1], K[0, 2] - truth.K[0, 2], K[1, 2] - truth.K[1, 2]]).max() < 0.003 * f
    assert projection_error(truth, K, D) < 1.0
    views = {v["name"]: v for v in document["calibration"]["views"]}
    assert not views["view_zoomed.png"]["kept"] and sum(v["kept"] for v in views.values()) >= 12
    assert 0.0 < document["calibration"]["rms_px"] < 0.3
    assert (tmp_path / "camera_coverage.png").stat().st_size > 1000
    camera = camera_from_dict(document["camera"], str(out))  # flight.yaml's camera section as it is
    np.testing.assert_allclose(camera.model.K, K)
    assert camera.model.lens is model and len(camera.model.distortion) == model.coefficients


@pytest.mark.parametrize("model", [LensModel.PINHOLE_RADTAN, LensModel.FISHEYE_EQUIDISTANT])
@pytest.mark.parametrize("text", ["circles:7x5:0.04", "rings:7x5:0.04:0.5"])
def test_circle_and_ring_grid_calibration(model, text, tmp_path):
    """A symmetric circle grid (cv2.findCirclesGrid) and a ring grid (fgloc's ellipse detector)
    rendered by the same true cameras: the same must-shows as the chessboard's, although the
    blobs' centroids and the ellipses' centres are not the projected centres."""
    truth = true_camera(model)
    rng = np.random.default_rng(7)
    board = CircleGrid(7, 5, 0.04, diameter=0.7, hole=0.35) if text.startswith("rings") else CircleGrid(7, 5, 0.04)
    renderer = BoardRenderer(truth)
    folder = tmp_path / "boards"
    folder.mkdir()
    for k, (R, t) in enumerate(spread_poses(truth, board, 14, rng, fill=0.45, max_tilt_deg=45.0)):
        cv2.imwrite(str(folder / f"view_{k:02d}.png"), renderer.render(board, R, t, blur=0.8, noise=2.0, rng=rng))
    out = tmp_path / "camera.yaml"
    result = CliRunner().invoke(app, ["calibrate-camera", str(folder), "--board", text, "--model", model.value, "--out", str(out)])
    assert result.exit_code == 0, result.output
    document = yaml.safe_load(out.read_text())
    K, D = np.array(document["camera"]["K"]), np.array(document["camera"]["distortion"])
    assert np.abs([K[0, 0] - truth.K[0, 0], K[1, 1] - truth.K[1, 1], K[0, 2] - truth.K[0, 2], K[1, 2] - truth.K[1, 2]]).max() < 0.003 * truth.K[0, 0]
    assert projection_error(truth, K, D) < 1.0
    assert sum(v["kept"] for v in document["calibration"]["views"]) >= 12 and 0.0 < document["calibration"]["rms_px"] < 0.3


def test_kalibr_camchain_import(tmp_path):
    # Kalibr's camchain for a camera looking down (z along -z of a FLU IMU), 2 cm in front.
    T_cam_imu = np.eye(4)
    R_CI = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # camera x = -y_FLU (right), y = -x_FLU, z = down
    T_cam_imu[:3, :3], T_cam_imu[:3, 3] = R_CI, -R_CI @ np.array([0.02, 0.0, -0.05])
    chain = {"cam0": {"camera_model": "pinhole", "intrinsics": [1350.0, 1351.0, 1352.0, 760.0], "distortion_model": "radtan",
                      "distortion_coeffs": [-0.04, 0.01, 0.0002, -0.0001], "resolution": [2704, 1520], "T_cam_imu": T_cam_imu.tolist(),
                      "timeshift_cam_imu": 0.0123, "line_delay": 1.2e-5}}
    (tmp_path / "camchain.yaml").write_text(yaml.safe_dump(chain))
    result = CliRunner().invoke(app, ["calibrate-camera", str(tmp_path / "camchain.yaml"), "--out", str(tmp_path / "camera.yaml")])
    assert result.exit_code == 0, result.output
    document = yaml.safe_load((tmp_path / "camera.yaml").read_text())
    camera = camera_from_dict(document["camera"])
    assert camera.model.K[0, 2] == 1352.0 and list(camera.model.distortion) == [-0.04, 0.01, 0.0002, -0.0001, 0.0]
    assert camera.time_offset == 0.0123 and abs(camera.readout - 1.2e-5 * 1519) < 1e-12
    R_BC, p_BC = np.array(document["extrinsics"]["R_BC"]), np.array(document["extrinsics"]["p_BC"])
    # In fgloc's body axes (x right, y forward, z up): the camera centre 2 cm forward, 5 cm down,
    # its optical axis down, its x axis to the right.
    np.testing.assert_allclose(p_BC, [0.0, 0.02, -0.05], atol=1e-12)
    np.testing.assert_allclose(R_BC[:, 2], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R_BC[:, 0], [1, 0, 0], atol=1e-12)
    # A pinhole-equidistant camchain becomes a fisheye camera section the flight format reads.
    chain["cam0"].update(distortion_model="equidistant", distortion_coeffs=[0.05, -0.02, 0.004, -0.001])
    (tmp_path / "camchain.yaml").write_text(yaml.safe_dump(chain))
    result = CliRunner().invoke(app, ["calibrate-camera", str(tmp_path / "camchain.yaml"), "--out", str(tmp_path / "fisheye.yaml")])
    assert result.exit_code == 0, result.output
    camera = camera_from_dict(yaml.safe_load((tmp_path / "fisheye.yaml").read_text())["camera"])
    assert camera.model.lens is LensModel.FISHEYE_EQUIDISTANT and list(camera.model.distortion) == [0.05, -0.02, 0.004, -0.001]


@pytest.mark.parametrize("text", ["chessboard:9x6", "board:9x6:0.03", "chessboard:9by6:0.03", "chessboard:1x6:0.03", "chessboard:9x6:-1",
                                  "chessboard:9x6:0.03:0.5", "rings:7x5:0.04:1.5", "rings:7x5:0.04:0.5:1"])
def test_bad_board_specs_are_refused(text):
    with pytest.raises(CalibrationError, match="board"):
        parse_board(text)


def test_a_folder_without_boards_is_a_typed_error(tmp_path):
    (tmp_path / "empty").mkdir()
    cv2.imwrite(str(tmp_path / "empty" / "grey.png"), np.full((60, 80), 128, np.uint8))
    result = CliRunner().invoke(app, ["calibrate-camera", str(tmp_path / "empty"), "--out", str(tmp_path / "camera.yaml")])
    assert result.exit_code == 2 and "found in 0 views" in " ".join(result.output.split()), result.output
    assert not (tmp_path / "camera.yaml").exists()
