"""Is a photograph linear? What a camera knows, what its first frame of a session shows, what it means for the maps.

Every ratio the method takes assumes pixel values proportional to the light
(after the black level). A backend declares what it delivers: raw sensor
data, a simulator or a machine-vision camera with gamma 1 is ``linear``; a
tone-mapping ISP, and 8-bit data whose response nobody vouches for (a UVC
webcam, a video file, an 8-bit capture folder), is ``nonlinear`` unless a
measured response curve makes it ``linearised`` or the operator declares it
``linear``. :func:`assess` adds what the data itself shows: 8-bit data as
bright in the mid-tones as an sRGB photograph (:func:`looks_gamma_encoded`)
is named as such, and makes an ``unknown`` verdict ``nonlinear``. The camera node runs it on the first frame of every session and
stamps the verdict on the session's frames; ``lightstage process`` runs it
on every photograph of a folder. Maps made from nonlinear frames are
flagged ``nonlinear`` in every pixel and never valid.
"""

from __future__ import annotations

import numpy as np


def looks_gamma_encoded(img: np.ndarray) -> bool:
    """Heuristic: 8-bit data as bright as an sRGB photo (the median lit pixel above mid-grey).

    Linear light-stage photographs exposed to keep highlights are dark in the
    mid-tones; their sRGB encodings are not (0.39 linear becomes 168 of 255).
    """
    if img.dtype != np.uint8:
        return False
    v = img[img > 0]
    return v.size > 0 and float(np.median(v)) > 128


def assess(image: np.ndarray, declared: str) -> tuple[str, list[str]]:
    """(linearity, findings) of a frame whose backend declared ``declared`` (see the module docstring)."""
    findings = []
    verdict = declared
    if image.dtype == np.uint8 and declared != "linearised":
        findings.append("8-bit image; ratios of gradient photographs need linear, high bit depth data")
        if looks_gamma_encoded(image):
            findings.append("it looks gamma-encoded: linearise it first (a response curve from `lightstage "
                            "calibrate response`), or capture raw")
            verdict = "nonlinear"
    if declared == "nonlinear":
        findings.append("the camera's response is not linear, or not known to be: give a response curve (`lightstage "
                        "calibrate response`), or declare `linearity: linear` if it is")
    if verdict == "nonlinear":
        findings.append("maps from these frames are flagged nonlinear and never valid")
    return verdict, findings
