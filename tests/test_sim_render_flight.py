"""The renderer on a simulated flight (fgloc.sim.simulate, 2 s of flight2): its truth conics are the
simulator's exact conics, rendered ring edges lie on them, and a saved flight directory with
rendered video loads back."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fgloc.base.flight import FrameIndex, load_flight
from fgloc.base.geometry.conics import normalize_conic
from fgloc.sim import simulate
from fgloc.sim.render import Scene, render_flight, render_frame
from test_sim_render import edge_errors


@pytest.fixture(scope="module")
def simulation():
    return simulate("flight2", seed=4, duration=2.0)


@pytest.fixture(scope="module")
def scene():
    return Scene.from_seed(4, texture_size=1024)


def test_truth_conics_equal_the_simulators(simulation, scene):
    """Same rings, same exposure-time convention: every conic the simulator reports for a frame is
    reproduced by the renderer's truth to rounding."""
    frames, exact = simulation.flight.frames, simulation.truth_conics
    matrices = exact.matrices()
    checked = 0
    for k in (3, 40):
        rendered = render_frame(simulation.world, scene, float(frames.t[k]))
        for i in np.flatnonzero(exact.frame == frames.frame[k]):
            truth = rendered.ring(int(exact.marker[i]), exact.ring[i])
            assert truth is not None, (k, exact.marker[i], exact.ring[i])
            assert np.allclose(normalize_conic(truth.conic), normalize_conic(matrices[i]), atol=1e-9)
            checked += 1
    assert checked >= 6


def test_rendered_edges_on_simulated_flight(simulation, scene):
    rendered = render_frame(simulation.world, scene, float(simulation.flight.frames.t[25]))
    camera = simulation.world.config.camera.model
    assert len(rendered.rings) == 4
    for truth in rendered.rings:
        errors = edge_errors(rendered, truth, camera)
        assert len(errors) > 60 and np.max(errors) < 0.5, (truth.marker, truth.ring, np.max(errors))


def test_saved_flight_with_video_loads(simulation, scene, tmp_path):
    directory = simulation.save(tmp_path / "f2")
    frames = simulation.flight.frames
    short = FrameIndex(frames.frame[:3], frames.t[:3])
    flight = simulation.flight
    flight_short = type(flight)(flight.config, flight.master, flight.imu, flight.ahrs, short, flight.conics, flight.truth)
    summary = render_flight(simulation.world, flight_short, directory, scene=scene)
    loaded = load_flight(directory, conics_file="truth_conics.csv")
    assert len(loaded.frames) == 3 and loaded.frames.file is None
    assert set(loaded.conics.source) == {"render-truth"} and set(loaded.conics.frame) <= set(short.frame)
    capture = cv2.VideoCapture(str(summary.video))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    ok, image = capture.read()
    capture.release()
    assert ok and image.shape[:2] == (1520, 2704)
