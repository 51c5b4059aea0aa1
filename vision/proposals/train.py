"""Training of the proposal network on rendered flights, and its ONNX export.

Training samples are downscaled grey frames with the true marker centres and outer radii (from a
rendered flight's ``truth_conics.csv``). Full frames are mostly empty sky/ground, so the loop trains
on random crops, most of them around a marker, with heavy photometric and geometric augmentation
(scale, flips, rotations, blur, noise, gain, gamma, rope-like lines, solid dark blobs as negatives)
so that the model carries over to flights and images it has not seen. Loss: CenterNet's
penalty-reduced focal loss on the heatmap plus L1 on the log radius at the centres.
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import cv2
import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F

from fgloc.base.errors import FlightFormatError
from fgloc.base.flight import FRAMES_CSV, Ring, atomic_write_bytes, atomic_write_text, read_config, read_frames
from fgloc.base.geometry.conics import coefficients_to_matrix, conic_to_ellipse
from vision.proposals.network import STRIDE, HeatmapNet, normalize

TRUTH_CONICS_CSV = "truth_conics.csv"


@dataclass
class FrameSample:
    """One training frame: downscaled grey image, true marker centres (K, 2) and outer radii (K,)
    in that image's pixels."""

    image: np.ndarray
    centers: np.ndarray
    radii: np.ndarray


@dataclass(frozen=True)
class TrainConfig:
    """Training recipe; stored in the JSON beside the exported model."""

    seed: int = 0
    minutes: float = 4.0
    crop: int = 80
    batch: int = 16
    learning_rate: float = 3e-3
    width: int = 16
    positive_fraction: float = 0.7
    scale_jitter: tuple[float, float] = (0.6, 1.6)
    threads: int = 2


@dataclass
class TrainReport:
    """What a training run did and how well the model finds markers on held-out frames."""

    iterations: int
    seconds: float
    final_loss: float
    validation: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Samples from rendered flights


def read_video_frames(directory: Path, indices: Sequence[int]) -> dict[int, np.ndarray]:
    """Grey frames of a flight directory by row index of frames.csv: from ``images/`` when
    frames.csv names files, else from ``video.mp4``."""
    frames = read_frames(directory / FRAMES_CSV)
    wanted = sorted(set(int(i) for i in indices))
    images: dict[int, np.ndarray] = {}
    if frames.file is not None:
        for i in wanted:
            image = cv2.imread(str(directory / "images" / frames.file[i]), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise FlightFormatError("image cannot be read", file=str(directory / "images" / frames.file[i]))
            images[i] = image
        return images
    video = directory / "video.mp4"
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise FlightFormatError("video cannot be opened", file=str(video))
    try:
        position = 0
        for i in wanted:
            while position < i:  # sequential grab: seeking in H.264 is neither exact nor faster here
                if not capture.grab():
                    return images
                position += 1
            ok, frame = capture.read()
            position += 1
            if not ok:
                break
            images[i] = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    finally:
        capture.release()
    return images


def sample_from_image(image: np.ndarray, centers_raw: np.ndarray, radii: np.ndarray, downscale: float) -> FrameSample:
    """A training sample from a raw full-resolution frame with its marker centres (raw px, (K, 2))
    and outer radii (px, (K,)): the frame is made grey and downscaled by ``downscale``."""
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    size = (int(round(gray.shape[1] / downscale)), int(round(gray.shape[0] / downscale)))
    small = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    centers = np.asarray(centers_raw, float).reshape(-1, 2) / downscale
    return FrameSample(small, centers, np.asarray(radii, float).reshape(-1) / downscale)


def samples_from_flight(directory: Path | str, downscale: float = 4.0, every: int = 5, max_frames: int | None = None) -> list[FrameSample]:
    """Training samples from a rendered flight: every ``every``-th frame, downscaled by
    ``downscale``, with marker centres and outer radii from truth_conics.csv (undistorted pixels,
    moved to the raw image with the flight's camera model)."""
    directory = Path(directory)
    config = read_config(directory / "flight.yaml")
    camera = config.camera.model
    truth = pd.read_csv(directory / TRUTH_CONICS_CSV)
    outer = truth[truth["ring"].astype(str).str.strip() == Ring.OUTER.value]
    frames = read_frames(directory / FRAMES_CSV)
    rows = list(range(0, len(frames), every))[: max_frames or None]
    images = read_video_frames(directory, rows)
    by_frame = {int(k): g for k, g in outer.groupby("frame")}
    samples = []
    for row, image in images.items():
        group = by_frame.get(int(frames.frame[row]))
        centers, radii = [], []
        if group is not None:
            for coefficients in group[["a", "b", "c", "d", "e", "f"]].to_numpy(float):
                ellipse = conic_to_ellipse(coefficients_to_matrix(coefficients))
                raw = camera.distort_pixels(np.array([ellipse.center]))[0]
                centers.append(raw / downscale)
                radii.append(np.sqrt(ellipse.major * ellipse.minor) / downscale)
        samples.append(sample_from_image(image, np.asarray(centers).reshape(-1, 2) * downscale, np.asarray(radii) * downscale, downscale))
    return samples


# --------------------------------------------------------------------------------------------
# Crops and augmentation


def _crop(sample: FrameSample, rng: np.random.Generator, config: TrainConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random (augmented) crop with its marker centres and radii in crop pixels."""
    n = config.crop
    scale = float(np.exp(rng.uniform(*np.log(config.scale_jitter))))
    side = n / scale
    h, w = sample.image.shape
    if len(sample.centers) and rng.random() < config.positive_fraction:
        anchor = sample.centers[rng.integers(len(sample.centers))]
        center = anchor + rng.uniform(-0.4, 0.4, 2) * side
    else:
        center = np.array([rng.uniform(0, w), rng.uniform(0, h)])
    angle = rng.choice([0.0, 90.0, 180.0, 270.0]) + rng.uniform(-20, 20)
    M = cv2.getRotationMatrix2D((float(center[0]), float(center[1])), angle, scale)
    M[:, 2] += np.array([n / 2, n / 2]) - center
    if rng.random() < 0.5:  # mirror
        M = np.array([[-1.0, 0, n - 1], [0, 1.0, 0]]) @ np.vstack([M, [0, 0, 1]])
    crop = cv2.warpAffine(sample.image, M, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    centers = (np.column_stack([sample.centers, np.ones(len(sample.centers))]) @ M.T) if len(sample.centers) else np.zeros((0, 2))
    radii = sample.radii * scale
    return _photometric(crop, rng), centers, radii


def _photometric(crop: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    image = crop.astype(np.float32)
    n = image.shape[0]
    if rng.random() < 0.3:  # rope-like dark line
        p = rng.uniform(0, n, 2)
        d = rng.normal(size=2)
        d /= np.linalg.norm(d) + 1e-9
        a, b = p - 2 * n * d, p + 2 * n * d
        cv2.line(image, tuple(int(v) for v in a), tuple(int(v) for v in b), float(rng.uniform(0, 90)), int(rng.integers(1, 4)), cv2.LINE_AA)
    if rng.random() < 0.3:  # solid dark blob: looks like a ring from afar, must not fire
        c = tuple(int(v) for v in rng.uniform(0, n, 2))
        axes = tuple(int(v) for v in rng.uniform(2, 12, 2))
        cv2.ellipse(image, c, axes, float(rng.uniform(0, 180)), 0, 360, float(rng.uniform(0, 80)), -1, cv2.LINE_AA)
    sigma = rng.uniform(0.0, 1.5)
    if sigma > 0.3:
        image = cv2.GaussianBlur(image, (0, 0), sigma)
    gain = float(np.exp(rng.normal(0.0, 0.3)))
    offset = float(rng.normal(0.0, 25.0))
    image = image * gain + offset
    gamma = float(np.exp(rng.normal(0.0, 0.25)))
    image = 255.0 * (np.clip(image, 0, 255) / 255.0) ** gamma
    image += rng.normal(0.0, rng.uniform(0.0, 10.0), image.shape).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)


def _targets(centers: np.ndarray, radii: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heatmap (G, G) with a Gaussian per marker peaking at 1 in its cell, log-radius map, mask."""
    g = size // STRIDE
    heat = np.zeros((g, g), np.float32)
    log_radius = np.zeros((g, g), np.float32)
    mask = np.zeros((g, g), np.float32)
    yy, xx = np.mgrid[0:g, 0:g]
    for (x, y), r in zip(centers, radii):
        cx, cy = x / STRIDE, y / STRIDE  # cell (i, j) sits on input pixel (STRIDE j, STRIDE i)
        if not (-0.5 <= cx < g - 0.5 and -0.5 <= cy < g - 0.5):
            continue
        sigma = max(0.6, 0.35 * r / STRIDE)
        heat = np.maximum(heat, np.exp(-0.5 * ((xx - cx) ** 2 + (yy - cy) ** 2) / sigma**2).astype(np.float32))
        i, j = int(round(cy)), int(round(cx))
        heat[i, j] = 1.0
        log_radius[i, j] = np.log(max(r, 0.5))
        mask[i, j] = 1.0
    return heat, log_radius, mask


def _batch(samples: Sequence[FrameSample], rng: np.random.Generator, config: TrainConfig):
    images, heats, radii, masks = [], [], [], []
    for _ in range(config.batch):
        crop, centers, r = _crop(samples[rng.integers(len(samples))], rng, config)
        heat, log_radius, mask = _targets(centers, r, config.crop)
        images.append(normalize(crop)[0])
        heats.append(heat)
        radii.append(log_radius)
        masks.append(mask)
    as_tensor = lambda a: torch.from_numpy(np.stack(a))  # noqa: E731
    return as_tensor(images), as_tensor(heats), as_tensor(radii), as_tensor(masks)


def _loss(logits: torch.Tensor, heat: torch.Tensor, log_radius: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """CenterNet focal loss (alpha 2, beta 4) + L1 on log radius at the centre cells."""
    z = logits[:, 0]
    log_p, log_1mp = F.logsigmoid(z), F.logsigmoid(-z)
    p = torch.sigmoid(z)
    positive = heat >= 1.0
    pos_loss = -((1 - p) ** 2 * log_p)[positive].sum()
    neg_loss = -((1 - heat) ** 4 * p**2 * log_1mp)[~positive].sum()
    count = positive.sum().clamp(min=1)
    radius_loss = (torch.abs(logits[:, 1] - log_radius) * mask).sum() / mask.sum().clamp(min=1)
    return (pos_loss + neg_loss) / count + radius_loss


# --------------------------------------------------------------------------------------------
# Training, validation, export


def train_heatmap(
    samples: Sequence[FrameSample],
    config: TrainConfig = TrainConfig(),
    validation: Sequence[FrameSample] = (),
    progress: Callable[[float, float], None] | None = None,
) -> tuple[HeatmapNet, TrainReport]:
    """Train the proposal network for ``config.minutes`` of wall time on random augmented crops of
    ``samples``; ``progress(fraction, loss)`` is called now and then. Returns the model in eval mode
    and a report with the held-out recall and false positives (:func:`evaluate_proposals`)."""
    if not samples:
        raise ValueError("no training samples")
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    # The crops are small: OpenCV's own thread pool would only fight torch's for the cores.
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(config.seed)
    model = HeatmapNet(config.width)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=1e-4)
    budget = 60.0 * config.minutes
    start = time.perf_counter()
    iteration, smoothed = 0, float("nan")
    model.train()
    while True:
        elapsed = time.perf_counter() - start
        if elapsed >= budget:
            break
        # Cosine decay on wall time, since the iteration count is not known in advance.
        for group in optimizer.param_groups:
            group["lr"] = config.learning_rate * 0.5 * (1 + np.cos(np.pi * min(elapsed / budget, 1.0)))
        images, heat, log_radius, mask = _batch(samples, rng, config)
        loss = _loss(model.logits(images), heat, log_radius, mask)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        value = float(loss.detach())
        smoothed = value if iteration == 0 else 0.98 * smoothed + 0.02 * value
        iteration += 1
        if progress is not None and iteration % 20 == 0:
            progress(min(elapsed / budget, 1.0), smoothed)
    model.eval()
    cv2.setNumThreads(cv_threads)
    report = TrainReport(iteration, time.perf_counter() - start, smoothed)
    if validation:
        from vision.proposals.heatmap import HeatmapConfig

        report.validation = {**evaluate_proposals(lambda image: _torch_propose(model, image), validation), "threshold": HeatmapConfig().threshold}
    return model, report


def _torch_propose(model: HeatmapNet, image: np.ndarray):
    from vision.proposals.common import Proposal, local_maxima
    from vision.proposals.heatmap import HeatmapConfig

    with torch.no_grad():
        h, w = image.shape
        padded = cv2.copyMakeBorder(image, 0, (-h) % STRIDE, 0, (-w) % STRIDE, cv2.BORDER_REPLICATE)
        out = model(torch.from_numpy(normalize(padded)))[0].numpy()
    threshold = HeatmapConfig().threshold
    return [Proposal((c * STRIDE, r * STRIDE), float(np.exp(out[1, r, c])), float(out[0, r, c])) for r, c in local_maxima(out[0], 2, threshold, 8)]


def evaluate_proposals(propose: Callable, samples: Sequence[FrameSample]) -> dict:
    """Recall (a marker has a proposal within 1.5 outer radii) and false proposals per frame."""
    found = total = false = 0
    for sample in samples:
        proposals = propose(sample.image)
        points = np.array([p.center for p in proposals]).reshape(-1, 2)
        used = np.zeros(len(points), bool)
        for center, radius in zip(sample.centers, sample.radii):
            total += 1
            if len(points):
                d = np.linalg.norm(points - center, axis=1)
                hit = d <= max(1.5 * radius, 3.0)
                if hit.any():
                    found += 1
                    used |= hit
        false += int((~used).sum())
    return {"frames": len(samples), "markers": total, "recall": found / max(total, 1), "false_per_frame": false / max(len(samples), 1)}


def export_onnx(model: HeatmapNet, path: Path | str, recipe: dict) -> Path:
    """Write the model as ONNX (opset 17, dynamic height/width) and ``recipe`` as JSON beside it,
    both atomically; returns the ONNX path."""
    import io

    path = Path(path)
    model = model.eval()
    buffer = io.BytesIO()
    example = torch.zeros(1, 1, 96, 96)
    with warnings.catch_warnings():
        # The TorchScript exporter warns that it is deprecated in favour of dynamo, which needs
        # onnxscript (not installed); the TorchScript path is the one cv2.dnn reads reliably.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", UserWarning)
        _export(model, example, buffer)
    atomic_write_bytes(path, buffer.getvalue())
    atomic_write_text(path.with_suffix(".json"), json.dumps(recipe, indent=2, default=_jsonable))
    return path


def _export(model: HeatmapNet, example: torch.Tensor, buffer) -> None:
    torch.onnx.export(
        model,
        example,
        buffer,
        input_names=["image"],
        output_names=["heatmap"],
        opset_version=17,
        dynamic_axes={"image": {2: "height", 3: "width"}, "heatmap": {2: "rows", 3: "cols"}},
        dynamo=False,
    )


def _jsonable(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(type(value))


def recipe_of(config: TrainConfig, report: TrainReport, data: dict) -> dict:
    """The JSON stored beside a model: training config, data description, report."""
    return {"train_config": asdict(config), "data": data, "report": asdict(report), "stride": STRIDE, "input": "grey uint8, (g/255-0.5)/0.25"}
