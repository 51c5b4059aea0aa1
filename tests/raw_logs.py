"""Raw logs as a survey crew brings them home, written from a simulated flight with the real
libraries (pandas CSV, rosbags, PyAV; a ULog by tests/ulog_writer.py, pyulog having no writer
of its own): the inputs of the import round-trip tests and of the worked
example of docs/real-flights.md. Each writer returns the spec fragment that reads its output back."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from fgloc.base.flight import Flight, config_to_dict
from fgloc.base.geometry.frames import enu_to_geodetic
from fgloc.base.geometry.so3 import quaternion_to_matrix
from fgloc.importers import conventions as cv
from fgloc.importers.timebase import unix_from_gps

GPS_WEEK = 2400
WEEK_SECONDS_AT_ZERO = 302400.0  # the flight's t = 0 falls mid-week
TIME_ZERO_GPS = GPS_WEEK * 604800.0 + WEEK_SECONDS_AT_ZERO
BOOT_AT = -37.25  # s: the bird logger booted before the flight's zero
VIDEO_START = 1.5  # s: the first frame's PTS is not zero
LEAP = 18


def write_template(flight: Flight, path: Path) -> None:
    """flight.yaml of the flight as a template (camera, extrinsics, markers, rope, noise)."""
    path.write_text(yaml.safe_dump(config_to_dict(flight.config), sort_keys=False))


def write_csv_logs(flight: Flight, folder: Path) -> dict:
    """An RTK/INS export (GPS week + seconds of week, lat/lon deg, h, roll/pitch/yaw deg NED/FRD),
    a bird logger (ms since boot, deg/s and g, FRD) and its AHRS export (UTC ISO times, Euler)."""
    folder.mkdir(parents=True, exist_ok=True)
    m = flight.master
    geodetic = enu_to_geodetic(m.position, flight.config.origin)
    euler = np.degrees(cv.matrices_to_euler(cv.attitude_from_flight(quaternion_to_matrix(m.quaternion), cv.WorldFrame.NED, cv.BodyFrame.FRD), "ZYX"))
    pd.DataFrame({
        "week": GPS_WEEK, "sow": [f"{WEEK_SECONDS_AT_ZERO + t:.6f}" for t in m.t],
        "lat": [f"{v:.11f}" for v in geodetic[:, 0]], "lon": [f"{v:.11f}" for v in geodetic[:, 1]], "h": [f"{v:.5f}" for v in geodetic[:, 2]],
        "yaw": [f"{v:.10f}" for v in euler[:, 0]], "pitch": [f"{v:.10f}" for v in euler[:, 1]], "roll": [f"{v:.10f}" for v in euler[:, 2]],
        "sd_e": m.std["east"] * 100.0, "sd_n": m.std["north"] * 100.0, "sd_u": m.std["up"] * 100.0,
    }).to_csv(folder / "ins.csv", index=False)
    frd = cv.rfu_to_body(cv.BodyFrame.FRD)
    gyro = np.degrees(flight.imu.gyro @ frd.T)
    accel = flight.imu.accel @ frd.T / cv.STANDARD_GRAVITY
    table = {"ms": [f"{(t - BOOT_AT) * 1e3:.4f}" for t in flight.imu.t]}
    table.update({f"g{a}": [f"{v:.12e}" for v in gyro[:, k]] for k, a in enumerate("xyz")})
    table.update({f"a{a}": [f"{v:.12e}" for v in accel[:, k]] for k, a in enumerate("xyz")})
    pd.DataFrame(table).to_csv(folder / "bird_imu.csv", index=False)
    a = flight.ahrs
    unix = unix_from_gps(TIME_ZERO_GPS + a.t, LEAP)
    stamps = pd.to_datetime(np.round(unix * 1e6).astype(np.int64), unit="us", utc=True).strftime("%Y-%m-%dT%H:%M:%S.%fZ")
    euler = np.degrees(cv.matrices_to_euler(cv.attitude_from_flight(quaternion_to_matrix(a.quaternion), cv.WorldFrame.NED, cv.BodyFrame.FRD), "ZYX"))
    pd.DataFrame({"utc": stamps, **{n: [f"{v:.10f}" for v in euler[:, k]] for k, n in enumerate(("yaw", "pitch", "roll"))}}).to_csv(folder / "bird_ahrs.csv", index=False)
    euler_ned = {"kind": "euler", "columns": ["yaw", "pitch", "roll"], "units": "deg", "sequence": "ZYX", "world": "ned", "body": "frd"}
    return {
        "sources": {"ins": {"format": "csv", "file": str(folder / "ins.csv")}, "logger": {"format": "csv", "file": str(folder / "bird_imu.csv")},
                    "ahrs": {"format": "csv", "file": str(folder / "bird_ahrs.csv")}},
        "master": {"source": "ins", "time": {"column": "sow", "base": "gps_week_seconds", "week_column": "week"},
                   "position": {"kind": "geodetic", "columns": ["lat", "lon", "h"], "units": ["deg", "deg", "m"]},
                   "attitude": euler_ned, "std": {"east": "sd_e", "north": "sd_n", "up": "sd_u"}, "std_units": "cm"},
        "imu": {"source": "logger", "time": {"column": "ms", "base": "boot", "units": "ms", "offset": TIME_ZERO_GPS + BOOT_AT},
                "gyro": {"columns": ["gx", "gy", "gz"], "units": "deg/s"}, "accel": {"columns": ["ax", "ay", "az"], "units": "g"}, "body": "frd"},
        "ahrs": {"source": "ahrs", "time": {"column": "utc", "base": "utc", "leap_seconds": LEAP}, "attitude": euler_ned},
    }


def write_video(times: np.ndarray, paths: list[Path], size: tuple[int, int] = (64, 48)) -> dict:
    """MP4 chapters (H.264 by PyAV) whose frames carry presentation times ``times`` + VIDEO_START
    (s) on the first chapter's clock; each later chapter starts again at PTS 0, as a GoPro's do."""
    import av

    rate = Fraction(90000)
    chunks = np.array_split(np.arange(len(times)), len(paths))
    for path, rows in zip(paths, chunks):
        shift = VIDEO_START if rows[0] == 0 else -times[rows[0]]
        with av.open(str(path), "w") as container:
            stream = container.add_stream("libx264", rate=30)
            stream.width, stream.height, stream.pix_fmt = size[0], size[1], "yuv420p"
            stream.time_base = 1 / rate
            stream.codec_context.time_base = 1 / rate
            for row in rows:
                image = np.full((size[1], size[0], 3), (row * 7) % 255, np.uint8)
                frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                frame.pts = int(round((times[row] + shift) * 90000))
                frame.time_base = 1 / rate
                for packet in stream.encode(frame):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
    return {"sources": {"gopro": {"format": "video", "files": [str(p) for p in paths]}},
            "frames": {"source": "gopro", "time": {"column": "pts", "base": "relative", "offset": -VIDEO_START}}}


def write_bag(flight: Flight, path: Path, ros1: bool = False, images: int = 0) -> dict:
    """A ROS bag (rosbags' writer): the UAV's NavSatFix and PoseStamped (ENU/FLU), the bird's
    sensor_msgs/Imu, its AHRS as QuaternionStamped and, with ``images``, the first camera frames
    (CompressedImage PNG in ROS 2, raw mono8 Image in ROS 1); header stamps are UTC Unix time."""
    import cv2
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]

    def header(t: float, frame: str, seq: int = 0):
        unix = unix_from_gps(TIME_ZERO_GPS + t, LEAP)
        sec = int(np.floor(unix))
        time = Time(sec=sec, nanosec=int(round((unix - sec) * 1e9)))
        return Header(seq=seq, stamp=time, frame_id=frame) if ros1 else Header(stamp=time, frame_id=frame)

    def quaternion(q_wxyz_rfu: np.ndarray):
        R = cv.attitude_from_flight(quaternion_to_matrix(q_wxyz_rfu[None]), cv.WorldFrame.ENU, cv.BodyFrame.FLU)
        w, x, y, z = cv.matrices_to_wxyz(R)[0]
        return Q(x=x, y=y, z=z, w=w)

    messages = []  # (topic, type, t, message)
    geodetic = enu_to_geodetic(flight.master.position, flight.config.origin)
    status = T["sensor_msgs/msg/NavSatStatus"](status=2, service=1)
    for k, t in enumerate(flight.master.t):
        fix = T["sensor_msgs/msg/NavSatFix"](header(t, "gps"), status, geodetic[k, 0], geodetic[k, 1], geodetic[k, 2], np.zeros(9), 0)
        messages.append(("/uav/fix", fix, t))
        pose = T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0), quaternion(flight.master.quaternion[k]))
        messages.append(("/uav/pose", T["geometry_msgs/msg/PoseStamped"](header(t, "map"), pose), t))
    flu = cv.rfu_to_body(cv.BodyFrame.FLU)
    no_orientation = np.zeros(9)
    no_orientation[0] = -1.0  # REP-145: this Imu carries no orientation
    for k, t in enumerate(flight.imu.t):
        g, a = flu @ flight.imu.gyro[k], flu @ flight.imu.accel[k]
        imu = T["sensor_msgs/msg/Imu"](header(t, "bird"), Q(x=0.0, y=0.0, z=0.0, w=1.0), no_orientation, V3(x=g[0], y=g[1], z=g[2]), np.zeros(9),
                                       V3(x=a[0], y=a[1], z=a[2]), np.zeros(9))
        messages.append(("/bird/imu", imu, t))
    for k, t in enumerate(flight.ahrs.t):
        messages.append(("/bird/ahrs", T["geometry_msgs/msg/QuaternionStamped"](header(t, "bird"), quaternion(flight.ahrs.quaternion[k])), t))
    # Camera frames: PNG-compressed in the ROS 2 bag, raw mono8 sensor_msgs/Image in the ROS 1 bag.
    image_topic = "/camera/image_raw" if ros1 else "/camera/image/compressed"
    for k in range(min(images, len(flight.frames))):
        pixels = np.full((48, 64), 10 * k % 255, np.uint8)
        if ros1:
            image = T["sensor_msgs/msg/Image"](header(flight.frames.t[k], "camera", k), 48, 64, "mono8", 0, 64, pixels.ravel())
        else:
            ok, data = cv2.imencode(".png", pixels)
            image = T["sensor_msgs/msg/CompressedImage"](header(flight.frames.t[k], "camera"), "png", np.frombuffer(data.tobytes(), np.uint8))
        messages.append((image_topic, image, flight.frames.t[k]))
    messages.sort(key=lambda item: item[2])
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(path, version=8)
    with writer:
        connections = {}
        for topic, message, t in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, message.__msgtype__, typestore=store)
            data = store.serialize_ros1(message, message.__msgtype__) if ros1 else store.serialize_cdr(message, message.__msgtype__)
            writer.write(connections[topic], int(round(unix_from_gps(TIME_ZERO_GPS + t, LEAP) * 1e9)), data)
    stamp = {"column": "header.stamp", "base": "unix", "leap_seconds": LEAP}
    spec = {
        "sources": {"bag": {"format": "rosbag", "file": str(path)}},
        "master": {"source": "bag", "topic": "/uav/fix", "time": stamp,
                   "position": {"kind": "geodetic", "columns": ["latitude", "longitude", "altitude"], "units": ["deg", "deg", "m"]},
                   "attitude": {"kind": "quaternion", "source": "bag", "topic": "/uav/pose", "time": stamp, "order": "wxyz", "world": "enu", "body": "flu",
                                "columns": ["pose.orientation.w", "pose.orientation.x", "pose.orientation.y", "pose.orientation.z"]}},
        "imu": {"source": "bag", "topic": "/bird/imu", "time": stamp, "body": "flu",
                "gyro": {"columns": [f"angular_velocity.{a}" for a in "xyz"], "units": "rad/s"},
                "accel": {"columns": [f"linear_acceleration.{a}" for a in "xyz"], "units": "m/s^2"}},
        "ahrs": {"source": "bag", "topic": "/bird/ahrs", "time": stamp,
                 "attitude": {"kind": "quaternion", "order": "xyzw", "world": "enu", "body": "flu", "columns": [f"quaternion.{a}" for a in "xyzw"]}},
    }
    if images:
        spec["frames"] = {"source": "bag", "topic": image_topic, "time": stamp}
    return spec


def write_ulog(flight: Flight, path: Path) -> dict:
    """A PX4 ULog (tests/ulog_writer.py, from the format's specification) as PX4 v1.14 logs them:
    ``vehicle_gps_position`` (lat/lon in 1e-7 deg, ``alt_ellipsoid`` in mm, ``time_utc_usec``),
    ``vehicle_attitude`` (float32 ``q`` w-x-y-z, FRD body to NED) for the UAV (instance 0) and, as a
    second instance, the bird's AHRS, and ``sensor_combined`` (float32 ``gyro_rad`` and
    ``accelerometer_m_s2``, FRD) for the bird's IMU; timestamps in us since boot (at BOOT_AT)."""
    from ulog_writer import Field, ULogWriter

    def boot_us(t: np.ndarray) -> np.ndarray:
        return np.round((np.asarray(t) - BOOT_AT) * 1e6).astype(np.int64)

    writer = ULogWriter(start_us=0)
    writer.add_info("sys_name", "PX4")
    writer.add_info("ver_sw_release", "v1.14.3")
    writer.add_format("vehicle_gps_position", [
        Field("uint64_t", "timestamp"), Field("uint64_t", "time_utc_usec"), Field("int32_t", "lat"), Field("int32_t", "lon"),
        Field("int32_t", "alt"), Field("int32_t", "alt_ellipsoid"), Field("float", "eph"), Field("float", "epv"), Field("uint8_t", "fix_type"),
    ])
    writer.add_format("vehicle_attitude", [Field("uint64_t", "timestamp"), Field("uint64_t", "timestamp_sample"), Field("float", "q", 4)])
    writer.add_format("sensor_combined", [
        Field("uint64_t", "timestamp"), Field("float", "gyro_rad", 3), Field("uint32_t", "gyro_integral_dt"),
        Field("int32_t", "accelerometer_timestamp_relative"), Field("float", "accelerometer_m_s2", 3),
        Field("uint32_t", "accelerometer_integral_dt"), Field("uint8_t", "accelerometer_clipping"),
    ])
    gps, uav = writer.subscribe("vehicle_gps_position"), writer.subscribe("vehicle_attitude")
    imu, ahrs = writer.subscribe("sensor_combined"), writer.subscribe("vehicle_attitude", multi_id=1)
    m = flight.master
    geodetic = enu_to_geodetic(m.position, flight.config.origin)
    utc = np.round(unix_from_gps(TIME_ZERO_GPS + m.t, LEAP) * 1e6).astype(np.int64)

    def ned_frd(quaternions: np.ndarray) -> np.ndarray:
        return cv.matrices_to_wxyz(cv.attitude_from_flight(quaternion_to_matrix(quaternions), cv.WorldFrame.NED, cv.BodyFrame.FRD))

    for k, stamp in enumerate(boot_us(m.t)):
        writer.write(gps, {"timestamp": stamp, "time_utc_usec": utc[k], "lat": round(geodetic[k, 0] * 1e7), "lon": round(geodetic[k, 1] * 1e7),
                           "alt": round((geodetic[k, 2] - 45.0) * 1e3), "alt_ellipsoid": round(geodetic[k, 2] * 1e3), "eph": 0.02, "epv": 0.03, "fix_type": 6})
    for k, (stamp, q) in enumerate(zip(boot_us(m.t), ned_frd(m.quaternion))):
        writer.write(uav, {"timestamp": stamp, "timestamp_sample": stamp, "q": q})
    frd = cv.rfu_to_body(cv.BodyFrame.FRD)
    period = int(round(1e6 / flight.config.imu.rate))
    for stamp, g, a in zip(boot_us(flight.imu.t), flight.imu.gyro @ frd.T, flight.imu.accel @ frd.T):
        writer.write(imu, {"timestamp": stamp, "gyro_rad": g, "gyro_integral_dt": period, "accelerometer_timestamp_relative": 0,
                           "accelerometer_m_s2": a, "accelerometer_integral_dt": period, "accelerometer_clipping": 0})
    for stamp, q in zip(boot_us(flight.ahrs.t), ned_frd(flight.ahrs.quaternion)):
        writer.write(ahrs, {"timestamp": stamp, "timestamp_sample": stamp, "q": q})
    writer.log(int(boot_us(m.t[:1])[0]), "[logger] logging started")
    writer.save(path)
    boot = {"column": "timestamp", "base": "boot", "units": "us", "offset": "gps", "leap_seconds": LEAP}
    quaternion = {"kind": "quaternion", "order": "wxyz", "world": "ned", "body": "frd", "columns": [f"q[{k}]" for k in range(4)]}
    return {
        "sources": {"px4": {"format": "ulog", "file": str(path)}},
        "master": {"source": "px4", "topic": "vehicle_gps_position", "time": boot,
                   "position": {"kind": "geodetic", "columns": ["lat", "lon", "alt_ellipsoid"], "units": ["degE7", "degE7", "mm"]},
                   "attitude": {**quaternion, "source": "px4", "topic": "vehicle_attitude", "time": boot}},
        "imu": {"source": "px4", "topic": "sensor_combined", "time": boot, "body": "frd",
                "gyro": {"columns": [f"gyro_rad[{k}]" for k in range(3)], "units": "rad/s"},
                "accel": {"columns": [f"accelerometer_m_s2[{k}]" for k in range(3)], "units": "m/s^2"}},
        "ahrs": {"source": "px4", "topic": "vehicle_attitude:1", "time": boot, "attitude": quaternion},
    }


def write_spec(path: Path, template: Path, *parts: dict, **extra) -> Path:
    """An import spec of the given fragments (their sources merged), t = 0 at TIME_ZERO_GPS."""
    spec = {"spec_version": 1, "template": str(template), "time_zero": TIME_ZERO_GPS, "sources": {}}
    for part in parts:
        spec["sources"].update(part.get("sources", {}))
        spec.update({k: v for k, v in part.items() if k != "sources"})
    spec.update(extra)
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path
