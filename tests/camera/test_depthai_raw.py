"""The OAK backend's raw path on real depthai ImgFrame objects (no device: a queue that hands them out)."""

import datetime
import time

import numpy as np
import pytest

from lightstage.nodes.camera.backends import CaptureFailed, DepthAIBackend, depthai_shot
from lightstage.nodes.camera.spec import SPEC
from tests.camera.test_raw import pack_raw10, pack_raw12

dai = pytest.importorskip("depthai")


def imgframe(mosaic, bits, *, start_s, exposure_s, iso=100, stride=None):
    h, w = mosaic.shape
    packed = (pack_raw10 if bits == 10 else pack_raw12)(mosaic, stride)
    f = dai.ImgFrame()
    f.setType(dai.ImgFrame.Type.RAW10 if bits == 10 else dai.ImgFrame.Type.RAW12)
    f.setWidth(w)
    f.setHeight(h)
    f.setStride(stride or len(packed) // h)
    f.setData(np.frombuffer(packed, np.uint8))
    cs = f.cam
    cs.exposureTimeUs, cs.sensitivityIso = int(exposure_s * 1e6), iso
    f.cam = cs
    f.setTimestamp(datetime.timedelta(seconds=start_s + exposure_s))  # the end of exposure
    return f


class Queue:
    def __init__(self, frames):
        self.frames = list(frames)

    def tryGet(self):
        return self.frames.pop(0) if self.frames else None


class Control:
    def __init__(self):
        self.sent = []

    def send(self, ctrl):
        self.sent.append(ctrl)


def backend(frames, **params):
    b = DepthAIBackend(SPEC.resolve_params({"backend": "depthai", "capture_timeout_s": 0.3, **params}))
    b.dai, b.queue, b.control, b.exposure_s = dai, Queue(frames), Control(), params.get("exposure_s", 0.05)
    return b


class State:
    session, step, attempt = "s", 0, 0


@pytest.mark.parametrize("bits", [10, 12])
def test_raw_frames_become_exact_linear_binned_images(bits):
    rng = np.random.default_rng(bits)
    mosaic = rng.integers(0, (1 << bits) - 1, (4, 8), dtype=np.uint16)
    shot = depthai_shot(imgframe(mosaic, bits, start_s=1.0, exposure_s=0.02, iso=200),
                        SPEC.resolve_params({"bayer": "RGGB", "black_level": 64.0}), dai)
    assert shot.linearity == "linear" and shot.bit_depth == bits
    assert shot.exposure_s == pytest.approx(0.02) and shot.gain == 2.0  # the frame's own exposure and ISO
    assert shot.black_level == 128.0 and shot.white_level == 2.0 * ((1 << bits) - 1)
    assert np.array_equal(shot.image[..., 0], 2 * mosaic[0::2, 0::2])
    assert np.array_equal(shot.image[..., 1], mosaic[0::2, 1::2] + mosaic[1::2, 0::2])
    assert np.array_equal(shot.image[..., 2], 2 * mosaic[1::2, 1::2])
    mono = depthai_shot(imgframe(mosaic, bits, start_s=1.0, exposure_s=0.02),
                        SPEC.resolve_params({"bayer": "mono", "black_level": 64.0}), dai)
    assert np.array_equal(mono.image, mosaic) and mono.black_level == 64.0


def test_capture_takes_the_first_frame_exposed_after_the_lights_settled_at_the_asked_exposure():
    mosaic = np.full((4, 8), 300, np.uint16)
    now = time.monotonic()
    frames = [imgframe(mosaic, 10, start_s=now - 0.05, exposure_s=0.01),          # began before the lights settled
              imgframe(mosaic + 1, 10, start_s=now + 0.01, exposure_s=0.01),      # the old exposure, after it
              imgframe(mosaic + 2, 10, start_s=now + 0.02, exposure_s=0.005)]     # the bracket asked for
    b = backend(frames, exposure_s=0.01)
    shot = b.capture(State(), settled_monotonic=now, exposure_s=0.005)
    assert shot.image[0, 0, 0] == 2 * 302 and len(b.control.sent) == 1  # one control: the new exposure
    with pytest.raises(CaptureFailed, match="no OAK frame exposed at 10 ms after the lights settled"):
        b.capture(State(), settled_monotonic=now)  # back to the configured 10 ms: the queue is empty
