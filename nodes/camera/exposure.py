"""Automatic exposure sets (HDR): which exposures a light state needs, from the photographs taken so far (pure).

A polished highlight under ``full`` can be 10^4 times brighter than black
fabric: more than one 12-bit exposure holds. The camera photographs each
light state at its base exposure first (right for the gradient patterns and
dark materials), then asks :func:`next_exposure`:

* while the shortest photograph has a pixel above ``headroom`` (90 %) of
  the range between black and white, take one ``ratio`` (4x) shorter;
* then, while the darkest lit pixel of the longest photograph (its 2nd
  percentile among pixels above 5 read-noise sigma) has an SNR below
  ``snr_min``, take one ``ratio`` longer;
* at most ``max_brackets`` photographs in all.

Every photograph taken (the metering ones included) is a bracket of the set
the separator merges, so nothing is taken twice.
"""

from __future__ import annotations

import numpy as np

from lightstage.messages.colour import channel_mean


def next_exposure(shots: list[tuple[float, np.ndarray]], *, black: float, white: float, e_per_dn: float = 0.0,
                  read_noise_dn: float = 0.0, ratio: float = 4.0, headroom: float = 0.9, snr_min: float = 10.0,
                  max_brackets: int = 4, min_exposure_s: float = 1e-6, max_exposure_s: float = 10.0) -> float | None:
    """The next exposure (seconds) for a light state photographed at ``shots`` [(exposure_s, image), ...], or None."""
    if len(shots) >= max_brackets:
        return None
    t_short, img_short = min(shots, key=lambda s: s[0])
    top = black + headroom * (white - black)
    if float(img_short.max()) >= top and t_short / ratio >= min_exposure_s:
        return t_short / ratio
    t_long, img_long = max(shots, key=lambda s: s[0])
    if t_long * ratio > max_exposure_s:
        return None
    signal = img_long.astype(np.float64) - black
    if signal.ndim == 3:
        signal = channel_mean(signal)
    lit = signal[signal > 5 * max(read_noise_dn, 1.0)]
    if lit.size == 0:
        return None  # nothing is lit: a longer exposure would not find an object either
    dark = float(np.percentile(lit, 2))
    shot_var = dark / e_per_dn if e_per_dn > 0 else 0.0
    snr = dark / np.sqrt(shot_var + read_noise_dn ** 2 + 1.0 / 12.0)
    return t_long * ratio if snr < snr_min else None
