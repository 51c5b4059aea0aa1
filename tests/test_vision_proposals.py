"""Marker proposals: classical dark-annulus response, heatmap network (ONNX through cv2.dnn),
training targets and export."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from vision.proposals import MODEL_FILE, ClassicalProposer, HeatmapProposer, default_proposer
from vision.proposals.network import HeatmapNet, normalize
from vision.proposals.train import FrameSample, TrainConfig, _targets, evaluate_proposals, export_onnx, sample_from_image, train_heatmap

from test_vision_tracking import ring_image


@pytest.fixture(scope="module")
def rendered_samples():
    """Downscaled frames of a flight seed that no shipped model was trained on, with truth."""
    from fgloc.base.geometry.conics import conic_to_ellipse
    from fgloc.sim import simulate
    from fgloc.sim.render import Scene, render_frame

    samples = []
    for scenario, seed in (("flight1", 77), ("flight3", 78)):
        simulation = simulate(scenario, seed=seed, duration=7.0)
        scene = Scene.from_seed(seed)
        for t in simulation.flight.frames.t[[60, 120, 180]]:
            rendered = render_frame(simulation.world, scene, float(t))
            outer = [r for r in rendered.rings if r.ring.value == "outer"]
            radii = [np.sqrt(e.major * e.minor) for e in (conic_to_ellipse(r.conic) for r in outer)]
            samples.append(sample_from_image(rendered.image, np.array([r.center_raw for r in outer]), np.array(radii), 4.0))
    return samples


def test_classical_proposer_finds_rings_not_blobs_or_lines():
    rng = np.random.default_rng(0)
    image = ring_image([(200, 150), (228, 150), (500, 300)], 6.5, shape=(380, 676), rng=rng)
    cv2.line(image, (0, 0), (676, 380), 20, 3)
    cv2.circle(image, (400, 100), 8, 20, -1)  # solid dark blob, no hole
    proposals = ClassicalProposer().propose(image, 3)
    found = sorted((round(p.center[0]), round(p.center[1])) for p in proposals)
    assert found == [(200, 150), (228, 150), (500, 300)]
    assert all(abs(p.radius - 6.5) <= 2.0 for p in proposals)


def test_classical_proposer_on_rendered_frames(rendered_samples):
    metrics = evaluate_proposals(lambda image: ClassicalProposer().propose(image, 4), rendered_samples)
    assert metrics["recall"] >= 0.9


def test_shipped_model_exists_is_small_and_has_its_recipe():
    assert MODEL_FILE.is_file() and MODEL_FILE.stat().st_size < 1_000_000
    recipe = json.loads(MODEL_FILE.with_suffix(".json").read_text())
    assert recipe["train_config"]["seed"] == 0 and recipe["report"]["iterations"] > 0
    assert isinstance(default_proposer(), HeatmapProposer)
    assert isinstance(default_proposer(Path("no/such/model.onnx")), ClassicalProposer)


def test_shipped_model_finds_markers_on_unseen_flights(rendered_samples):
    metrics = evaluate_proposals(lambda image: HeatmapProposer().propose(image, 4), rendered_samples)
    assert metrics["recall"] >= 0.95, metrics
    assert metrics["false_per_frame"] <= 2.0, metrics


def test_cv2_dnn_runs_the_exported_network_like_torch(tmp_path):
    torch.manual_seed(0)
    model = HeatmapNet(8).eval()
    with torch.no_grad():  # non-trivial batch-norm statistics, so that folding them is tested
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
    path = export_onnx(model, tmp_path / "m.onnx", {"note": "test"})
    assert json.loads(path.with_suffix(".json").read_text()) == {"note": "test"}
    image = (np.random.default_rng(1).random((100, 172)) * 255).astype(np.uint8)  # not a multiple of 4
    ours = HeatmapProposer(path).heatmap(image)
    padded = cv2.copyMakeBorder(image, 0, 0, 0, 0, cv2.BORDER_REPLICATE)
    with torch.no_grad():
        reference = model(torch.from_numpy(normalize(padded)))[0].numpy()
    assert ours.shape == reference.shape == (2, 25, 43)
    assert np.abs(ours - reference).max() < 1e-4


def test_targets_peak_at_the_marker_cell():
    heat, log_radius, mask = _targets(np.array([[41.0, 22.0]]), np.array([6.0]), 96)
    i, j = np.unravel_index(np.argmax(heat), heat.shape)
    assert (i, j) == (round(22 / 4), round(41 / 4)) and heat[i, j] == 1.0
    assert mask.sum() == 1 and log_radius[i, j] == pytest.approx(np.log(6.0))


def test_training_reduces_the_loss_on_synthetic_rings():
    rng = np.random.default_rng(2)
    samples = []
    for _ in range(6):
        centers = rng.uniform([30, 30], [290, 210], (2, 2))
        samples.append(FrameSample(ring_image([tuple(c) for c in centers], 6.0, rng=rng), centers, np.full(2, 6.0)))
    losses = []
    _, report = train_heatmap(samples, TrainConfig(minutes=0.08, batch=8, threads=1), progress=lambda f, loss: losses.append(loss))
    assert report.iterations >= 20 and len(losses) >= 1
    assert report.final_loss < 0.7 * losses[0]
