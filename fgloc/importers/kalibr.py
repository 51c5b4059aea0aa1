"""Kalibr camchain import: a ``camchain-imucam.yaml`` from Kalibr's camera-IMU calibration to
fgloc's camera section and camera mounting.

Kalibr's conventions: ``intrinsics: [fu, fv, pu, pv]``; ``pinhole`` with ``radtan`` distortion
``[k1, k2, r1, r2]`` (OpenCV's k1, k2, p1, p2) or ``equidistant`` ``[k1, k2, k3, k4]`` (OpenCV's
fisheye); ``T_cam_imu`` maps IMU-frame points into the camera frame; ``timeshift_cam_imu`` is
``t_imu = t_cam + shift`` (fgloc's ``camera.time_offset``); ``line_delay`` (rolling-shutter
calibration) is the time between rows, so the readout is ``line_delay * (height - 1)``. The IMU's
axes are whatever the IMU driver uses (ROS: FLU); ``imu_body`` says which.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from fgloc.base.errors import CalibrationError
from fgloc.base.geometry.camera import LensModel
from fgloc.importers.conventions import BodyFrame, rfu_to_body


def read_camchain(path: Path | str, camera: str = "cam0", imu_body: BodyFrame = BodyFrame.FLU, fps: float = 30.0) -> dict:
    """camera.yaml content (``camera`` and ``extrinsics`` sections) of one camera of a camchain."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise CalibrationError(f"{path}: not a readable camchain YAML ({error})") from error
    if not isinstance(data, dict) or camera not in data:
        raise CalibrationError(f"{path}: no camera {camera!r} (has {sorted(data) if isinstance(data, dict) else []})")
    cam = data[camera]
    try:
        fu, fv, pu, pv = (float(v) for v in cam["intrinsics"])
        width, height = (int(v) for v in cam["resolution"])
        model, distortion_model = str(cam["camera_model"]), str(cam["distortion_model"])
        coefficients = [float(v) for v in cam["distortion_coeffs"]]
    except (KeyError, TypeError, ValueError) as error:
        raise CalibrationError(f"{path}: {camera} lacks intrinsics, resolution, camera_model or distortion ({error})") from error
    if model != "pinhole" or distortion_model not in ("radtan", "equidistant") or len(coefficients) != 4:
        raise CalibrationError(f"{path}: {camera} is {model}-{distortion_model}; fgloc reads pinhole-radtan and pinhole-equidistant")
    section = {
        "K": [[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]],
        "distortion": coefficients + [0.0] if distortion_model == "radtan" else coefficients,
        "width": width,
        "height": height,
        "fps": float(fps),
        "readout": float(cam.get("line_delay", 0.0)) * (height - 1),
        "time_offset": float(cam.get("timeshift_cam_imu", 0.0)),
    }
    if distortion_model == "equidistant":
        section["model"] = LensModel.FISHEYE_EQUIDISTANT.value
    document = {"camera": section}
    if "T_cam_imu" in cam:
        T = np.asarray(cam["T_cam_imu"], float)
        if T.shape != (4, 4) or np.abs(T[:3, :3] @ T[:3, :3].T - np.eye(3)).max() > 1e-6:
            raise CalibrationError(f"{path}: {camera}.T_cam_imu is not a 4x4 rigid transform")
        R_CI, t_CI = T[:3, :3], T[:3, 3]
        R_BI = rfu_to_body(imu_body).T  # IMU axes to fgloc's RFU body axes
        document["extrinsics"] = {"R_BC": (R_BI @ R_CI.T).tolist(), "p_BC": (R_BI @ (-R_CI.T @ t_CI)).tolist()}
    return document
