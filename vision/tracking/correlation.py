"""Correlation-filter trackers in numpy: MOSSE (Bolme et al. 2010), KCF with a Gaussian kernel
(Henriques et al. 2015) and a DSST-style scale filter (Danelljan et al. 2014/2017) for either.

All filters work on single-channel grey patches resampled to a fixed template size, so the cost per
frame does not depend on the target's size. Each update reports the Peak-to-Sidelobe Ratio of the
correlation response; below ``psr_threshold`` the tracker does not learn from the frame and reports
the frame as lost, so that the caller can go back to detection instead of drifting.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

import cv2
import numpy as np

# Half-width of the window around the peak that PSR leaves out of the sidelobe (11 x 11, Bolme 2010).
PSR_EXCLUSION_HALF_WIDTH = 5


class TrackerKind(str, Enum):
    """Which translation filter a :class:`CorrelationTracker` runs."""

    MOSSE = "mosse"
    KCF = "kcf"


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of a correlation tracker.

    ``padding``: search window side / target side. ``template``: side (px) of the square patch the
    window is resampled to. ``output_sigma``: label Gaussian sigma as a fraction of the target side
    in template pixels. ``learning_rate``: running-average weight of each new frame.
    ``regularization``: the filters' lambda. ``kernel_sigma``: KCF Gaussian kernel width.
    ``psr_threshold``: below it the frame is lost (no learning). ``scale_adaptive``: run the DSST
    scale filter with ``scale_count`` scales ``scale_step`` apart on ``scale_template``-pixel patches.
    """

    kind: TrackerKind = TrackerKind.KCF
    padding: float = 2.5
    template: int = 32
    output_sigma: float = 0.1
    learning_rate: float = 0.075
    regularization: float = 1e-4
    kernel_sigma: float = 0.5
    psr_threshold: float = 7.0
    scale_adaptive: bool = False
    scale_count: int = 17
    scale_step: float = 1.03
    scale_template: int = 16
    scale_learning_rate: float = 0.025
    min_size: float = 4.0


@dataclass(frozen=True)
class TrackState:
    """Result of one tracker update: target centre (x, y) and size (w, h) in image pixels, the PSR
    of the response, and whether the frame counts as tracked (``psr >= threshold``)."""

    center: tuple[float, float]
    size: tuple[float, float]
    psr: float
    ok: bool

    @property
    def box(self) -> tuple[float, float, float, float]:
        """(x0, y0, w, h) of the target box."""
        return (self.center[0] - 0.5 * self.size[0], self.center[1] - 0.5 * self.size[1], self.size[0], self.size[1])


def peak_to_sidelobe_ratio(response: np.ndarray, peak: tuple[int, int] | None = None) -> float:
    """PSR = (peak - mean(sidelobe)) / std(sidelobe) of a correlation response, the sidelobe being
    everything outside the 11 x 11 window around the peak (Bolme et al. 2010). ``peak`` (row, col)
    defaults to the arg-max."""
    if peak is None:
        peak = np.unravel_index(int(np.argmax(response)), response.shape)
    r, c = int(peak[0]), int(peak[1])
    mask = np.ones(response.shape, dtype=bool)
    h = PSR_EXCLUSION_HALF_WIDTH
    mask[max(r - h, 0) : r + h + 1, max(c - h, 0) : c + h + 1] = False
    sidelobe = response[mask]
    if sidelobe.size < 2:
        return 0.0
    std = float(sidelobe.std())
    return float((response[r, c] - sidelobe.mean()) / max(std, 1e-12))


def gaussian_label(shape: tuple[int, int], sigma: float) -> np.ndarray:
    """A Gaussian peak of width ``sigma`` rolled so that its maximum sits at index (0, 0): then the
    peak of a correlation response is directly the shift of the target."""
    rows, cols = shape
    y = np.arange(rows) - rows // 2
    x = np.arange(cols) - cols // 2
    g = np.exp(-0.5 * (y[:, None] ** 2 + x[None, :] ** 2) / sigma**2)
    return np.roll(g, (-(rows // 2), -(cols // 2)), axis=(0, 1))


def _subpixel(response: np.ndarray, r: int, c: int) -> tuple[float, float]:
    """Parabolic refinement of a peak on a circular response; returns the (row, col) offset."""
    rows, cols = response.shape

    def vertex(minus: float, centre: float, plus: float) -> float:
        denominator = minus - 2.0 * centre + plus
        return 0.0 if abs(denominator) < 1e-12 else float(np.clip(0.5 * (minus - plus) / denominator, -0.5, 0.5))

    dr = vertex(response[(r - 1) % rows, c], response[r, c], response[(r + 1) % rows, c])
    dc = vertex(response[r, (c - 1) % cols], response[r, c], response[r, (c + 1) % cols])
    return dr, dc


def crop_resized(image: np.ndarray, center: tuple[float, float], size: tuple[float, float], out: tuple[int, int]) -> np.ndarray:
    """The ``size`` (w, h) window of ``image`` centred at ``center`` (x, y), bilinearly resampled to
    ``out`` (w, h) with replicated borders: one affine warp, no intermediate copy of the window."""
    sx = size[0] / out[0]
    sy = size[1] / out[1]
    # Maps output pixel centres to input coordinates (OpenCV pixel centres are integers).
    M = np.array(
        [[sx, 0.0, center[0] - 0.5 * size[0] + 0.5 * sx - 0.5], [0.0, sy, center[1] - 0.5 * size[1] + 0.5 * sy - 0.5]]
    )
    return cv2.warpAffine(
        image, M, out, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
    )


def _preprocess(patch: np.ndarray, window: np.ndarray) -> np.ndarray:
    """Log intensity, zero mean, unit norm, cosine window (Bolme 2010): lowers the influence of
    lighting and of the patch border on the circular correlation."""
    x = np.log1p(patch.astype(np.float32))
    x -= x.mean()
    x /= max(float(np.sqrt((x * x).mean())), 1e-6)
    return x * window


class CorrelationTracker:
    """One target, one correlation filter (MOSSE or Gaussian-kernel KCF), optionally a DSST scale
    filter. ``init`` on a grey image with the target's centre and size, then ``update`` per frame."""

    def __init__(self, config: TrackerConfig = TrackerConfig()):
        self.config = config
        n = config.template
        self._window = np.outer(np.hanning(n), np.hanning(n)).astype(np.float32)
        self._label_f = np.fft.fft2(gaussian_label((n, n), max(config.output_sigma * n / config.padding, 0.5)))
        if config.scale_adaptive:
            s = config.scale_count
            exponents = np.arange(s) - (s - 1) / 2
            self._scale_factors = config.scale_step ** exponents
            sigma = np.sqrt(s) / 4.0
            label = np.exp(-0.5 * exponents**2 / sigma**2)
            self._scale_label_f = np.fft.fft(np.roll(label, -(s // 2)))
            self._scale_window = np.hanning(s + 2)[1:-1]
        self.center = (0.0, 0.0)
        self.size = (0.0, 0.0)
        self.last: TrackState | None = None

    # -- translation ------------------------------------------------------------------------
    def _window_size(self) -> tuple[float, float]:
        side = self.config.padding * max(self.size)
        return (side, side)  # square window: the template is square and the rings are round

    def _features(self, image: np.ndarray, center: tuple[float, float]) -> np.ndarray:
        n = self.config.template
        return _preprocess(crop_resized(image, center, self._window_size(), (n, n)), self._window)

    def _kernel_f(self, xf: np.ndarray, x: np.ndarray, zf: np.ndarray, z: np.ndarray) -> np.ndarray:
        """FFT of the Gaussian kernel correlation of two patches (Henriques 2015, eq. 31)."""
        cross = np.real(np.fft.ifft2(np.conj(xf) * zf))
        d = (np.sum(x * x) + np.sum(z * z) - 2.0 * cross) / x.size
        return np.fft.fft2(np.exp(-np.maximum(d, 0.0) / self.config.kernel_sigma**2))

    def _perturbed(self, image: np.ndarray) -> list[np.ndarray]:
        """The initial window plus small random rotations and scalings of it (Bolme 2010 trains
        MOSSE's first filter on such a set: one sample alone gives a brittle filter)."""
        n = self.config.template
        raw = crop_resized(image, self.center, self._window_size(), (n, n))
        rng = np.random.default_rng(0)  # fixed: the tracker is deterministic
        samples = [_preprocess(raw, self._window)]
        for _ in range(8):
            M = cv2.getRotationMatrix2D((0.5 * (n - 1), 0.5 * (n - 1)), float(rng.uniform(-10, 10)), float(rng.uniform(0.95, 1.05)))
            warped = cv2.warpAffine(raw, M, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            samples.append(_preprocess(warped, self._window))
        return samples

    def _train(self, x: np.ndarray | list[np.ndarray], rate: float) -> None:
        c = self.config
        if c.kind is TrackerKind.MOSSE:
            xs = x if isinstance(x, list) else [x]
            xfs = [np.fft.fft2(v) for v in xs]
            numerator = sum(self._label_f * np.conj(v) for v in xfs) / len(xfs)
            denominator = sum(v * np.conj(v) for v in xfs) / len(xfs)
            if rate >= 1.0:
                self._numerator, self._denominator = numerator, denominator
            else:
                self._numerator = (1 - rate) * self._numerator + rate * numerator
                self._denominator = (1 - rate) * self._denominator + rate * denominator
        else:
            xf = np.fft.fft2(x)
            alpha_f = self._label_f / (self._kernel_f(xf, x, xf, x) + c.regularization)
            if rate >= 1.0:
                self._alpha_f, self._model_x = alpha_f, x
            else:
                self._alpha_f = (1 - rate) * self._alpha_f + rate * alpha_f
                self._model_x = (1 - rate) * self._model_x + rate * x
            self._model_xf = np.fft.fft2(self._model_x)

    def _response(self, z: np.ndarray) -> np.ndarray:
        zf = np.fft.fft2(z)
        if self.config.kind is TrackerKind.MOSSE:
            h = self._numerator / (self._denominator + self.config.regularization * z.size)
            return np.real(np.fft.ifft2(h * zf))
        return np.real(np.fft.ifft2(self._alpha_f * self._kernel_f(self._model_xf, self._model_x, zf, z)))

    # -- scale (DSST) ----------------------------------------------------------------------
    def _scale_features(self, image: np.ndarray) -> np.ndarray:
        """(scales, d) matrix: the target box at each scale, resampled and flattened (DSST)."""
        m = self.config.scale_template
        rows = []
        for factor, weight in zip(self._scale_factors, self._scale_window):
            patch = crop_resized(image, self.center, (self.size[0] * factor, self.size[1] * factor), (m, m))
            x = np.log1p(patch.astype(np.float32)).ravel()
            x -= x.mean()
            rows.append(weight * x)
        return np.asarray(rows)

    def _train_scale(self, image: np.ndarray, rate: float) -> None:
        sf = np.fft.fft(self._scale_features(image), axis=0)
        numerator = self._scale_label_f[:, None] * np.conj(sf)
        denominator = np.sum(np.real(sf * np.conj(sf)), axis=1)
        if rate >= 1.0:
            self._scale_numerator, self._scale_denominator = numerator, denominator
        else:
            self._scale_numerator = (1 - rate) * self._scale_numerator + rate * numerator
            self._scale_denominator = (1 - rate) * self._scale_denominator + rate * denominator

    def _estimate_scale(self, image: np.ndarray) -> float:
        sf = np.fft.fft(self._scale_features(image), axis=0)
        response = np.real(np.fft.ifft(np.sum(self._scale_numerator * sf, axis=1) / (self._scale_denominator + 1e-2)))
        best = int(np.argmax(response))
        return float(self._scale_factors[(best + len(response) // 2) % len(response)])

    # -- public ----------------------------------------------------------------------------
    def init(self, image: np.ndarray, center: tuple[float, float], size: tuple[float, float]) -> None:
        """Start tracking the target of ``size`` (w, h) at ``center`` (x, y) in a grey image."""
        s = max(float(max(size)), self.config.min_size)
        self.center = (float(center[0]), float(center[1]))
        self.size = (s, s)
        if self.config.kind is TrackerKind.MOSSE:
            self._train(self._perturbed(image), 1.0)
        else:
            self._train(self._features(image, self.center), 1.0)
        if self.config.scale_adaptive:
            self._train_scale(image, 1.0)
        self.last = TrackState(self.center, self.size, float("inf"), True)

    def update(self, image: np.ndarray) -> TrackState:
        """Locate the target in the next grey image; learn from it only when the PSR passes."""
        c = self.config
        z = self._features(image, self.center)
        response = self._response(z)
        r, col = np.unravel_index(int(np.argmax(response)), response.shape)
        psr = peak_to_sidelobe_ratio(response, (r, col))
        ok = psr >= c.psr_threshold
        if ok:
            dr, dc = _subpixel(response, r, col)
            n = c.template
            shift_r = ((r + n // 2) % n - n // 2) + dr
            shift_c = ((col + n // 2) % n - n // 2) + dc
            cell = self._window_size()[0] / n
            self.center = (self.center[0] + shift_c * cell, self.center[1] + shift_r * cell)
            if c.scale_adaptive:
                factor = self._estimate_scale(image)
                side = max(self.size[0] * factor, c.min_size)
                self.size = (side, side)
            self._train(self._features(image, self.center), c.learning_rate)
            if c.scale_adaptive:
                self._train_scale(image, c.scale_learning_rate)
        self.last = TrackState(self.center, self.size, psr, ok)
        return self.last


def make_tracker(name: str, **overrides) -> CorrelationTracker:
    """A tracker by name: ``mosse``, ``kcf``, ``dsst`` (MOSSE + scale filter, as in DSST) or
    ``kcf-dsst`` (KCF + scale filter); keyword overrides go into :class:`TrackerConfig`."""
    # KCF's kernel response is smoother than MOSSE's, so its PSR on clutter runs higher: measured on
    # noise patches (max ~8 vs ~5) against >= 15 on a tracked ring, hence a higher threshold.
    presets = {
        "mosse": TrackerConfig(kind=TrackerKind.MOSSE, learning_rate=0.125),
        "kcf": TrackerConfig(kind=TrackerKind.KCF, psr_threshold=10.0),
        "dsst": TrackerConfig(kind=TrackerKind.MOSSE, learning_rate=0.125, scale_adaptive=True),
        "kcf-dsst": TrackerConfig(kind=TrackerKind.KCF, psr_threshold=10.0, scale_adaptive=True),
    }
    if name not in presets:
        raise ValueError(f"unknown tracker {name!r} (known: {sorted(presets)})")
    return CorrelationTracker(replace(presets[name], **overrides))


TRACKER_NAMES = ("mosse", "kcf", "dsst", "kcf-dsst")
