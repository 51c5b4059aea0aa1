"""The fisheye lens end to end: a short simulated conic-level flight through an equidistant fisheye
(cv2.fisheye / Kalibr 'equidistant'), saved and read back with flight.yaml's ``camera.model``,
estimated by the batch smoother and the UKF to the accuracy of the same flight through the pinhole
camera with the same ``K``; and the lens's place in the front end (raw rows, edge-noise stretch)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from evaluation.metrics import rmse
from fgloc.base.errors import FlightFormatError, SimulationError
from fgloc.base.flight import load_flight
from fgloc.base.flight.io import camera_from_dict, camera_to_dict
from fgloc.base.geometry.camera import LensModel
from fgloc.estimation.measurements.fixes import edge_noise_scale
from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, run_smoother
from fgloc.estimation.ukf import FilterMethod, run_filter
from fgloc.sim import load_scenario, simulate
from fgloc.sim.scenarios import scenario_from_dict

DURATION = 10.0
SEED = 11
FISHEYE_D = (0.05, -0.02, 0.004, -0.001)


def _scenario(lens: LensModel):
    scenario = load_scenario("flight2").with_duration(DURATION)
    if lens is LensModel.FISHEYE_EQUIDISTANT:
        # The pinhole's focal length: at the image centre, where the bird hangs, both see alike.
        scenario = scenario.with_fisheye(FISHEYE_D)
    return scenario


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    out = {}
    for lens in LensModel:
        folder = tmp_path_factory.mktemp(lens.value)
        simulate(_scenario(lens), seed=SEED).save(folder / "flight", force=True)
        out[lens] = load_flight(folder / "flight")
    return out


def test_fisheye_flight_yaml_round_trip(flights):
    flight = flights[LensModel.FISHEYE_EQUIDISTANT]
    camera = flight.config.camera.model
    assert camera.lens is LensModel.FISHEYE_EQUIDISTANT
    np.testing.assert_array_equal(camera.distortion, FISHEYE_D)
    pinhole_K = flights[LensModel.PINHOLE_RADTAN].config.camera.model.K
    np.testing.assert_allclose(camera.K, pinhole_K, rtol=1e-9)
    section = camera_to_dict(flight.config.camera)
    assert section["model"] == "fisheye" and camera_from_dict(section).model.lens is LensModel.FISHEYE_EQUIDISTANT
    # A pinhole section is written without ``model`` (older readers), and read back as pinhole.
    assert "model" not in camera_to_dict(flights[LensModel.PINHOLE_RADTAN].config.camera)
    with pytest.raises(FlightFormatError, match=r"column 'camera.model'.*'kannala' is not one of \['pinhole', 'fisheye'\]"):
        camera_from_dict({**section, "model": "kannala"}, "flight.yaml")
    with pytest.raises(FlightFormatError, match=r"column 'camera.distortion'.*expected 4 finite numbers"):
        camera_from_dict({**section, "distortion": [0.0] * 5}, "flight.yaml")


def test_fisheye_flight_estimated_like_the_pinhole_one(flights):
    """Batch and UKF on the fisheye flight reach the pinhole flight's accuracy (same dynamics and
    sensors, same K; only the lens and with it the conics' noise differ)."""
    errors = {}
    for lens, flight in flights.items():
        batch = run_smoother(flight, SmootherMethod.BATCH, SmootherOptions())
        assert batch.diagnostics["converged"]
        ukf = run_filter(flight, FilterMethod.UKF)
        errors[lens] = (rmse(batch.trajectory, flight.truth), rmse(ukf.trajectory, flight.truth))
    pinhole, fisheye = errors[LensModel.PINHOLE_RADTAN], errors[LensModel.FISHEYE_EQUIDISTANT]
    for method, (p, f) in enumerate(zip(pinhole, fisheye)):
        # Per axis: within 50 % of the pinhole's RMSE or 1 cm, whichever is larger.
        assert np.all(f < np.maximum(1.5 * p, p + 0.01)), (method, p, f)
    assert np.all(fisheye[0] < 0.12) and np.all(fisheye[1] < 0.3), fisheye


def test_rows_and_edge_noise_follow_the_lens(flights):
    camera = flights[LensModel.FISHEYE_EQUIDISTANT].config.camera.model
    centre = camera.K[:2, 2]
    # On the axis the lens neither stretches nor moves; 45 deg off axis an equidistant fisheye
    # stretches radially by 1/cos^2 and tangentially by tan/theta: noise std grows by s^1.5.
    theta = np.radians(45.0)
    point = centre + camera.K[0, 0] * np.array([[np.tan(theta), 0.0]])
    s = np.sqrt(np.linalg.det(np.linalg.inv(camera.distortion_jacobian(camera.pixels_to_normalized(point)))))
    assert edge_noise_scale(camera, centre[None])[0] == pytest.approx(1.0, abs=1e-9)
    assert edge_noise_scale(camera, point)[0] == pytest.approx(s**1.5, rel=1e-9)
    assert 1.4 < s < 1.8
    # The rolling-shutter row of a conic is its raw row: an undistorted row far from the centre
    # lies farther out than the raw one.
    below = centre + np.array([[0.0, 600.0]])
    raw_row = camera.distort_pixels(below)[0, 1]
    assert centre[1] < raw_row < below[0, 1] - 30.0
    assert yaml.safe_load(yaml.safe_dump(camera_to_dict(flights[LensModel.FISHEYE_EQUIDISTANT].config.camera)))["model"] == "fisheye"


def test_scenario_files_name_the_lens():
    scenario = scenario_from_dict({"camera": {"lens": "fisheye", "distortion": list(FISHEYE_D), "hfov_deg": 120.0}})
    assert scenario.camera.lens is LensModel.FISHEYE_EQUIDISTANT and scenario.camera.distortion == FISHEYE_D
    with pytest.raises(SimulationError, match="camera.distortion must have 4 coefficients for camera.lens fisheye"):
        scenario_from_dict({"camera": {"lens": "fisheye"}})  # flight2's five pinhole coefficients
    with pytest.raises(SimulationError, match="camera.lens"):
        scenario_from_dict({"camera": {"lens": "omnidirectional"}})
