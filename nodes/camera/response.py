"""Camera response curves: measured from an exposure sweep, applied to 8-bit frames to make them linear.

A camera that tone-maps or gamma-encodes (a UVC webcam, an ISP output)
reports ``z = f(E t)`` for irradiance E and exposure t. The response curve
is the inverse, ``lin[z] ~ E t`` up to one scale, one table of 256 values
per channel. It is recovered from photographs of a static scene at several
known exposures by the method of Debevec and Malik ("Recovering high dynamic
range radiance maps from photographs", SIGGRAPH 1997; OpenCV's
``createCalibrateDebevec``), or Robertson, Borman and Stevenson (ICIP 1999;
``createCalibrateRobertson``).

Applying it (:meth:`ResponseCurve.apply`) maps each 8-bit value through the
table: the result is float32, scaled so that ``lin[255]`` (per channel) is
255, with a black level of 0 (the curve has absorbed it) and a white level
of ``lin[255]``: a value of 255 is clipped, whatever the curve.

File format (JSON, ``lightstage-response/1``)::

    {"format": "lightstage-response/1", "camera": "cam0", "method": "debevec",
     "channels": 3, "table": [[... 256 values ...], ...], "usable": [lo, hi],
     "exposures_s": [...], "created": "2026-12-15T07:00:00", "residual": 0.004}

``usable`` is the range of values the sweep constrained well (both ends of
the curve rest on few samples and on the smoothness prior).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT = "lightstage-response/1"
METHODS = ("debevec", "robertson")


class ResponseError(ValueError):
    """A response curve or sweep that cannot be used (the message says why)."""


@dataclass
class ResponseCurve:
    table: np.ndarray  # (256, channels) float: linear value of each 8-bit code, lin[255] = 255
    method: str = "debevec"
    camera: str = ""
    usable: tuple[int, int] = (0, 255)
    exposures_s: list[float] = field(default_factory=list)
    residual: float = 0.0
    created: str = ""

    @property
    def channels(self) -> int:
        return self.table.shape[1]

    def apply(self, image: np.ndarray) -> np.ndarray:
        """An 8-bit image (h, w) or (h, w, c) -> linear float32 of the same shape."""
        if image.dtype != np.uint8:
            raise ResponseError(f"a response curve applies to 8-bit frames, this one is {image.dtype}")
        tab = self.table.astype(np.float32)
        if image.ndim == 2:
            return (tab[:, 0] if self.channels == 1 else tab.mean(axis=1))[image]
        if image.shape[2] != self.channels:
            if self.channels == 1:
                return tab[:, 0][image]
            raise ResponseError(f"the curve has {self.channels} channels, the frame {image.shape[2]}")
        out = np.empty(image.shape, np.float32)
        for c in range(self.channels):
            np.take(tab[:, c], image[..., c], out=out[..., c])
        return out

    @property
    def white(self) -> float:
        return float(self.table[255].max())

    def noise_model(self) -> dict:
        """The linearised frames' noise in their units, as a linear sensor's model (``Frame.noise``).

        An 8-bit code z stands for a step ``lin[z+1] - lin[z]`` of the linear value, so its rounding error has
        the variance ``step^2 / 12``. Through a gamma-like curve that grows about like the value itself, as
        shot noise does: the model gives the electrons per unit (``e_per_dn``) that matches it at mid-range
        codes and a read noise that matches the darkest usable codes. (The sensor's own noise, before the
        curve, comes on top: it is not known here.)
        """
        lin = self.table.mean(axis=1)
        step = np.diff(lin)  # step[z] = lin[z + 1] - lin[z]
        var = step * step / 12.0
        lo, hi = max(self.usable[0], 1), min(self.usable[1], 254)
        mid = np.arange(max(lo, 32), min(hi, 224) + 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = lin[mid] / var[mid]
        ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
        e = float(np.median(ratio)) if ratio.size else 0.0
        return {"e_per_dn": e, "read_noise_dn": float(np.sqrt(var[lo]))}

    def to_dict(self) -> dict:
        return {"format": FORMAT, "camera": self.camera, "method": self.method, "channels": self.channels,
                "table": np.asarray(self.table, float).T.round(6).tolist(), "usable": list(self.usable),
                "exposures_s": list(self.exposures_s), "residual": self.residual, "created": self.created}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_dict(cls, d: dict, where: str = "response curve") -> "ResponseCurve":
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ResponseError(f"{where}: not a {FORMAT} document")
        try:
            table = np.asarray(d["table"], float).T
        except (KeyError, ValueError, TypeError) as exc:
            raise ResponseError(f"{where}: unreadable table ({exc})") from None
        if table.ndim != 2 or table.shape[0] != 256 or table.shape[1] not in (1, 3):
            raise ResponseError(f"{where}: the table must hold 1 or 3 channels of 256 values")
        if not np.all(np.isfinite(table)) or np.any(np.diff(table, axis=0) < 0) or table[255].min() <= 0:
            raise ResponseError(f"{where}: the table must be finite, non-decreasing and positive at 255")
        lo, hi = d.get("usable", [0, 255])
        return cls(table, str(d.get("method", "")), str(d.get("camera", "")), (int(lo), int(hi)),
                   [float(t) for t in d.get("exposures_s", [])], float(d.get("residual", 0.0)),
                   str(d.get("created", "")))

    @classmethod
    def load(cls, path: str | Path) -> "ResponseCurve":
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ResponseError(f"{path}: cannot read the response curve ({exc})") from None
        return cls.from_dict(doc, str(path))


def calibrate(images: list[np.ndarray], exposures_s: list[float], *, method: str = "debevec",
              samples: int = 200, smoothness: float = 10.0, camera: str = "") -> ResponseCurve:
    """Recover the response curve from photographs of a static scene (8-bit, RGB or grey) at ``exposures_s``."""
    import cv2

    if method not in METHODS:
        raise ResponseError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
    if len(images) != len(exposures_s) or len(images) < 3:
        raise ResponseError(f"need at least 3 photographs with one exposure each, got {len(images)} and "
                            f"{len(exposures_s)}")
    if any(t <= 0 or not np.isfinite(t) for t in exposures_s):
        raise ResponseError("exposures must be positive and finite")
    if len(set(exposures_s)) != len(exposures_s):
        raise ResponseError("two photographs share an exposure: each must have its own")
    shape = images[0].shape
    for img in images:
        if img.dtype != np.uint8 or img.shape != shape:
            raise ResponseError(f"every photograph must be 8-bit and {shape}, got {img.dtype} {img.shape}")
    grey = len(shape) == 2
    src = [np.ascontiguousarray(np.repeat(i[..., None], 3, -1) if grey else i[..., ::-1]) for i in images]
    times = np.asarray(exposures_s, np.float32)
    cal = cv2.createCalibrateDebevec(samples=samples, lambda_=smoothness) if method == "debevec" else \
        cv2.createCalibrateRobertson(max_iter=60, threshold=1e-6)
    resp = cal.process(src, times)[:, 0, ::-1].astype(float)  # (256, 3) RGB
    if grey:
        resp = resp[:, :1]
    resp = np.maximum.accumulate(np.maximum(resp, 1e-12), axis=0)  # monotone: noise at the ends can dip
    table = resp / resp[255] * 255.0
    usable, residual = _consistency(table.mean(axis=1), images, times)
    return ResponseCurve(table, method, camera, usable, [float(t) for t in exposures_s], round(residual, 6),
                         time.strftime("%Y-%m-%dT%H:%M:%S"))


def _consistency(lin: np.ndarray, images: list[np.ndarray], times: np.ndarray, *, tolerance: float = 0.005,
                 min_count: int = 50) -> tuple[tuple[int, int], float]:
    """The codes the sweep shows the curve right for, and the median disagreement there.

    Each pixel seen unclipped at two or more exposures gets one irradiance (the mean of ``lin[z] / t``
    over them); a code is trusted when at least ``min_count`` occurrences agree with their pixels'
    irradiance to ``tolerance`` on average. The usable range is the longest run of trusted codes.
    """
    stack = np.stack([np.asarray(i, np.int64).reshape(-1) for i in images])  # (exposures, values)
    value = lin[stack] / times[:, None]
    inside = (stack > 0) & (stack < 255)
    count = inside.sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(inside, value, 0).sum(0) / count
        rel = value / mean - 1
    use = inside & (count >= 2)[None, :]
    codes, errs = stack[use], rel[use]
    n = np.bincount(codes, minlength=256)
    bias = np.bincount(codes, weights=errs, minlength=256) / np.maximum(n, 1)
    trusted = (n >= min_count) & (np.abs(bias) <= tolerance)
    runs, start = [], None
    for z in range(257):
        if z < 256 and trusted[z]:
            start = z if start is None else start
        elif start is not None:
            runs.append((start, z - 1))
            start = None
    lo, hi = max(runs, key=lambda r: r[1] - r[0]) if runs else (0, 255)
    ok = (codes >= lo) & (codes <= hi)
    return (int(lo), int(hi)), float(np.median(np.abs(errs[ok]))) if ok.any() else float("nan")
