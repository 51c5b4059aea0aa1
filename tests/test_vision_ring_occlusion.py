"""vision.ring_detection: when a marker's two edges are not concentric (the rope pulled one fit off
centre), the edge with the smaller support is the covered one; a covered outer edge is kept for
tracking but not published, so the marker's fix comes from its unoccluded inner edge."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.base.geometry.conics import EllipseParameters, ellipse_to_conic
from vision import ring_detection
from vision.pipeline import _ConicRows
from vision.tracking.refine import RefinedRing
from vision.types import MarkerFix, RingDetection, Source
from synthetic_flight import make_config


def _ring(center, radius):
    return ellipse_to_conic(EllipseParameters(center, radius, radius, 0.0))


def _detect(monkeypatch, outer_center, outer_support, inner_support):
    """RingDetector.refine with the two edge measurements given (outer radius 26 px, inner 10.7 px)."""
    found = {True: RefinedRing(_ring(outer_center, 26.0), outer_support, 0.05),
             False: RefinedRing(_ring((500.0, 400.0), 10.7), inner_support, 0.05)}
    monkeypatch.setattr(ring_detection, "refine_ring", lambda image, conic, shift, dark_inside, camera: found[dark_inside])
    detector = ring_detection.RingDetector(make_config(), detector=lambda *a, **k: [])
    previous = RingDetection(_ring((500.0, 400.0), 26.0), _ring((500.0, 400.0), 10.7), (500.0, 400.0), 26.0, 1.0)
    return detector.refine(np.zeros((800, 1000), np.uint8), previous, (0.0, 0.0))


def _published(detection):
    rows = _ConicRows()
    rows.add(0.0, 0, 1, MarkerFix(detection, Source.TRACK))
    return rows.series()


def test_concentric_edges_are_both_published(monkeypatch):
    detection = _detect(monkeypatch, (500.1, 400.0), 0.9, 1.0)
    assert detection.outer_published and detection.inner is not None
    assert sorted(_published(detection).ring) == ["inner", "outer"]
    assert detection.score == pytest.approx(0.95)


def test_covered_outer_edge_is_not_published(monkeypatch):
    detection = _detect(monkeypatch, (500.8, 400.0), 0.8, 1.0)
    assert not detection.outer_published and detection.outer is not None  # kept for tracking
    series = _published(detection)
    assert list(series.ring) == ["inner"] and series.score[0] == pytest.approx(1.0)


def test_covered_inner_edge_is_dropped(monkeypatch):
    detection = _detect(monkeypatch, (500.8, 400.0), 1.0, 0.8)
    assert detection.outer_published and detection.inner is None
    assert list(_published(detection).ring) == ["outer"]
