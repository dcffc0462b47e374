"""Feature statistics for a LeRobot export, computed the way lerobot 0.4.x computes them.

Trainers normalise with ``meta.stats`` (mean/std or quantiles), so an exported dataset must
carry the numbers lerobot itself would have written for the same frames. lerobot's recipe,
re-implemented here without importing it (mirrorgen never imports lerobot):

* **Per episode, per feature.** Numbers: statistics over the episode's frames, per element
  (``min``, ``max``, ``mean``, ``std`` as the population standard deviation, ``count`` = frames)
  and the quantiles ``q01 q10 q50 q90 q99`` read off a 5000-bin histogram spanning
  ``[min - 1e-10, max + 1e-10]`` with linear interpolation inside the bin. Scalars per frame
  (``timestamp``, ``index``...) give shape ``(1,)``. An episode of one frame has its quantiles
  equal to its mean.
* **Images and videos.** A subset of frames, evenly spaced (``estimate_num_samples``: all
  frames up to 100, then ``n ** 0.75`` up to 10 000), per channel, on pixel values / 255, shape
  ``(3, 1, 1)``; frames of 300 px or more are strided down towards 150 px first.
* **Whole dataset.** The episodes' statistics combined one episode at a time as lerobot's
  ``aggregate_stats`` does: min of mins, max of maxes, count-weighted means, the parallel
  variance formula for ``std``, and count-weighted means of each quantile.

Image statistics use the pixels' true squares (float): lerobot's own pass squares ``uint8``
arrays, which overflow and give a ``std`` near 0 for images; see README "LeRobot".
"""
from __future__ import annotations

import numpy as np

__all__ = ["QUANTILES", "episode_stats", "combine_stats", "feature_stats", "sample_frame_indices",
           "image_stats"]

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(q * 100):02d}" for q in QUANTILES)
HISTOGRAM_BINS = 5000


def _quantiles(hist: np.ndarray, edges: np.ndarray, count: int) -> list[float]:
    """Each of QUANTILES read off one histogram, interpolating linearly inside its bin."""
    cumsum = np.cumsum(hist)
    out = []
    for q in QUANTILES:
        target = q * count
        i = int(np.searchsorted(cumsum, target))
        if i == 0:
            out.append(float(edges[0]))
        elif i >= len(cumsum):
            out.append(float(edges[-1]))
        elif cumsum[i] == cumsum[i - 1]:
            out.append(float(edges[i]))
        else:
            before = cumsum[i - 1]
            out.append(float(edges[i] + (target - before) / (cumsum[i] - before) * (edges[i + 1] - edges[i])))
    return out


def _columns_stats(x: np.ndarray, count: int) -> dict[str, np.ndarray]:
    """Statistics of each column of a (rows, columns) array; quantiles by histogram."""
    x64 = x.astype(np.float64, copy=False)
    out = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": x64.mean(axis=0)}
    if x.shape[0] < 2:
        out["std"] = x64.std(axis=0)
        out["count"] = np.array([count])
        for key in QUANTILE_KEYS:
            out[key] = out["mean"].copy()
        return out
    out["std"] = np.sqrt(np.maximum(0.0, (x64 ** 2).mean(axis=0) - out["mean"] ** 2))
    out["count"] = np.array([count])
    quantiles = {key: [] for key in QUANTILE_KEYS}
    for j in range(x.shape[1]):
        # numpy's equal-width path: the same bins as np.linspace(lo, hi, 5001) edges, without sorting
        hist, edges = np.histogram(x[:, j], bins=HISTOGRAM_BINS,
                                   range=(out["min"][j] - 1e-10, out["max"][j] + 1e-10))
        for key, value in zip(QUANTILE_KEYS, _quantiles(hist, edges, x.shape[0])):
            quantiles[key].append(value)
    out.update({key: np.asarray(v) for key, v in quantiles.items()})
    return out


def _value_counts(x: np.ndarray) -> list[np.ndarray]:
    """How often each of the 256 values occurs in each uint8 column. OpenCV's histogram is
    several times faster than numpy's bincount here; it counts in float32, exact below 2**24
    pixels, which every sample of lerobot's size (<= 10 000 frames of <= 300 px) is."""
    if x.shape[0] < 1 << 24 and x.shape[1] <= 512:
        import cv2

        image = np.ascontiguousarray(x).reshape(-1, 1, x.shape[1])
        return [cv2.calcHist([image], [j], None, [256], [0, 256]).ravel().astype(np.float64)
                for j in range(x.shape[1])]
    return [np.bincount(x[:, j], minlength=256).astype(np.float64) for j in range(x.shape[1])]


def _uint8_columns_stats(x: np.ndarray, count: int) -> dict[str, np.ndarray]:
    """:func:`_columns_stats` of uint8 columns from each column's 256 value counts: the same
    numbers (a value's histogram bin is the bin of every pixel with that value), without
    sorting millions of pixels."""
    values = np.arange(256, dtype=np.float64)
    counts = _value_counts(x)
    present = [np.flatnonzero(c) for c in counts]
    out = {"min": np.array([p[0] for p in present], dtype=np.uint8),
           "max": np.array([p[-1] for p in present], dtype=np.uint8)}
    n = x.shape[0]
    out["mean"] = np.array([c @ values / n for c in counts])
    squares = np.array([c @ values ** 2 / n for c in counts])
    out["std"] = np.sqrt(np.maximum(0.0, squares - out["mean"] ** 2))
    out["count"] = np.array([count])
    quantiles = {key: [] for key in QUANTILE_KEYS}
    for j, c in enumerate(counts):
        edges = np.linspace(float(out["min"][j]) - 1e-10, float(out["max"][j]) + 1e-10, HISTOGRAM_BINS + 1)
        bins = np.clip(np.searchsorted(edges, values[present[j]], side="right") - 1, 0, HISTOGRAM_BINS - 1)
        hist = np.bincount(bins, weights=c[present[j]], minlength=HISTOGRAM_BINS)
        for key, value in zip(QUANTILE_KEYS, _quantiles(hist, edges, n)):
            quantiles[key].append(value)
    out.update({key: np.asarray(v) for key, v in quantiles.items()})
    return out


def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """One numeric feature of one episode: ``values`` is (T,) or (T, D)."""
    values = np.asarray(values)
    flat = values.reshape(-1, 1) if values.ndim == 1 else values.reshape(values.shape[0], -1)
    return _columns_stats(flat, values.shape[0])


def sample_frame_indices(n: int) -> np.ndarray:
    """Which frames of an ``n``-frame episode lerobot samples for image statistics."""
    samples = max(min(100, n), min(int(n ** 0.75), 10_000))
    return np.round(np.linspace(0, n - 1, samples)).astype(int)


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """One image feature of one episode: ``frames`` is uint8 (T, H, W, C)."""
    picked = frames[sample_frame_indices(frames.shape[0])]
    h, w = picked.shape[1:3]
    if max(h, w) >= 300:
        step = int(w / 150) if w > h else int(h / 150)
        picked = picked[:, ::step, ::step]
    flat = picked.reshape(-1, picked.shape[-1])
    stats = (_uint8_columns_stats(flat, picked.shape[0]) if flat.dtype == np.uint8 and flat.shape[0] >= 2
             else _columns_stats(flat, picked.shape[0]))
    return {k: v if k == "count" else (np.asarray(v, dtype=np.float64) / 255.0).reshape(-1, 1, 1)
            for k, v in stats.items()}


def episode_stats(columns: dict[str, np.ndarray], images: dict[str, np.ndarray]) -> dict[str, dict]:
    """Statistics of one episode: numeric ``columns`` and uint8 ``images`` by feature name."""
    out = {key: feature_stats(v) for key, v in columns.items()}
    out.update({key: image_stats(v) for key, v in images.items()})
    return out


def _combine_feature(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    counts = np.stack([a["count"], b["count"]])
    total = counts.sum(axis=0)
    means = np.stack([a["mean"], b["mean"]])
    variances = np.stack([a["std"] ** 2, b["std"] ** 2])
    while counts.ndim < means.ndim:
        counts = counts[..., None]
    mean = (means * counts).sum(axis=0) / total
    variance = ((variances + (means - mean) ** 2) * counts).sum(axis=0) / total
    out = {"min": np.minimum(a["min"], b["min"]), "max": np.maximum(a["max"], b["max"]),
           "mean": mean, "std": np.sqrt(variance), "count": total}
    for key in QUANTILE_KEYS:
        out[key] = (np.stack([a[key], b[key]]) * counts).sum(axis=0) / total
    return out


def combine_stats(total: dict[str, dict] | None, episode: dict[str, dict]) -> dict[str, dict]:
    """The dataset's statistics after one more episode (lerobot adds episodes one by one)."""
    if total is None:
        return episode
    out = {}
    for key in dict.fromkeys([*total, *episode]):   # ordered: the same file every run
        if key in total and key in episode:
            out[key] = _combine_feature(total[key], episode[key])
        else:
            out[key] = total.get(key, episode.get(key))
    return out


def stats_json(stats: dict[str, dict]) -> dict:
    """JSON-ready (lists of floats/ints) in feature order as given."""
    return {key: {k: np.asarray(v).tolist() for k, v in feature.items()} for key, feature in stats.items()}
