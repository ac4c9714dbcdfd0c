"""Camera backends behind one interface: ``sim``, ``opencv`` (UVC, V4L2, video files,
image sequences), ``depthai`` (Luxonis OAK, depthai v3 API) and ``pylon``
(Basler and other GenICam cameras through pypylon).

A backend is opened once (``open``: raise :class:`CameraUnavailable` with a
clear message if the camera is not there), prepared per session
(``begin_session``), and asked for photographs of each light state
(``capture(state, settled_monotonic, exposure_s)``): the first frame whose
exposure *started* once the lights had settled (``settled_monotonic``, on
this host's monotonic clock: the latch plus the session's ``settle_s``; the
state is announced at the latch, so it may arrive before), at ``exposure_s``
(None: the configured one; an HDR set asks for several). It returns a :class:`Shot`,
which says what its pixels are (``linearity``: ``messages.types.LINEARITY``).
``dark_frame`` photographs the dark stage (the lights stay off while the
cameras prepare): the node measures the black level from it when
``black_level`` is -1.
"""

from __future__ import annotations

import glob
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np


SPIN_S = 0.0005  # the last stretch of a wait for a trigger, spun rather than slept


def sleep_until(deadline: float) -> None:
    """Wait until ``time.monotonic()`` reaches ``deadline``, the last :data:`SPIN_S` spinning: a sleeping thread
    wakes 0.1-0.3 ms late on a busy machine, and a trigger fired that late is time every step loses."""
    left = deadline - time.monotonic()
    if left > SPIN_S:
        time.sleep(left - SPIN_S)
    while time.monotonic() < deadline:
        os.sched_yield()


class CameraUnavailable(RuntimeError):
    """The camera cannot be opened or has gone away (message says which and why)."""


class CaptureFailed(RuntimeError):
    """One frame could not be captured (the light controller retries the step)."""


@dataclass
class Shot:
    image: np.ndarray
    exposure_s: float
    gain: float
    black_level: float
    white_level: float
    bit_depth: int
    capture_ns: int  # wall-clock ns at the start of the exposure
    noise: dict = field(default_factory=dict)
    radiance_scale: float = 0.0
    linearity: str = "linear"


class CameraBackend:
    name = "base"

    def __init__(self, params: dict, camera_name: str = "cam0"):
        self.params = params
        self.camera_name = camera_name  # the node's name: the frames' camera id

    def open(self) -> dict:
        return {}

    def begin_session(self, start, progress=None) -> None:
        """``start`` is the SessionStart message; ``progress(stage, done, total)``, if given, hears of a long
        preparation (it runs on the node's worker thread)."""

    def capture(self, state, settled_monotonic: float, exposure_s: float | None = None, bracket: int = 0) -> Shot:
        """A photograph of ``state`` (``bracket``: its index in an HDR set, for backends that seed noise)."""
        raise NotImplementedError

    def dark_frame(self) -> np.ndarray:
        """A photograph of the dark stage at the configured exposure (for the black level)."""
        raise CaptureFailed(f"the {self.name} backend cannot take a dark frame: give black_level explicitly")

    def close(self) -> None:
        pass

    def image_size(self) -> tuple[int, int]:
        """(width, height) of the images: the parameters', or what an open camera reports when they are 0."""
        return self.params["width"], self.params["height"]

    def geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """(K 3x3, world-from-camera pose 4x4) from the node's calibration parameters."""
        from lightstage.messages.geometry import intrinsics_matrix, look_at_pose
        p = self.params
        w, h = self.image_size()
        if p["intrinsics"]:
            fx, fy, cx, cy = p["intrinsics"]
            K = intrinsics_matrix(fx, fy, cx, cy)
        else:
            f = (w / 2) / np.tan(np.radians(p["fov_deg"]) / 2)
            K = intrinsics_matrix(f, f, w / 2, h / 2)
        pose = np.asarray(p["pose"], float).reshape(4, 4) if p["pose"] else look_at_pose(p["eye"], p["target"], p["up"])
        return K, pose


# ---------------------------------------------------------------- sim


class SimBackend(CameraBackend):
    """Renders the session's scene for the pattern and polarization the lights show."""

    name = "sim"

    def open(self) -> dict:
        if self.params["truth"]:
            from lightstage.messages.rig import RigError, load_rig
            try:
                self.truth_rig = load_rig(self.params["truth"])
            except RigError as exc:
                raise CameraUnavailable(f"sim truth: {exc}") from None
        return {}

    def believed_camera(self):
        """The camera as the parameters (or the rig file) describe it."""
        from .sim.scenes import SimCamera
        p = self.params
        return SimCamera(p["width"], p["height"], p["fov_deg"], tuple(p["eye"]), tuple(p["target"]), tuple(p["up"]),
                         intrinsics=tuple(p["intrinsics"]), pose_rows=tuple(p["pose"]),
                         distortion=tuple(p["distortion"]), supersample=p["supersample"])

    def begin_session(self, start, progress=None) -> None:
        from lightstage.messages.layouts import Layout
        from .sim.rig import SensorParams, SimRig, SimTruth
        p = self.params
        cam = self.believed_camera()
        truth_rig = getattr(self, "truth_rig", None)
        truth = None
        if truth_rig is not None:
            if getattr(self, "_truth", None) is None:
                self._truth = SimTruth.from_rig(truth_rig, self.camera_name, cam)
            truth = self._truth
        sensor = SensorParams(exposure_s=p["exposure_s"], gain=p["gain"], radiance_scale=p["radiance_scale"],
                              black_level=p["black_level"], bit_depth=p["bit_depth"], e_per_dn=p["e_per_dn"],
                              read_noise_dn=p["read_noise_dn"], noise=p["noise"], specular_leak=p["specular_leak"],
                              diffuse_leak=p["diffuse_leak"], led_radius_deg=p["led_radius_deg"])
        layout = Layout.from_dict(start.layout)
        if truth is not None and truth.layout.n != layout.n:
            raise ValueError(f"the sim truth has {truth.layout.n} lights, the session's layout {layout.n}")
        self.rig = SimRig(start.session, self.camera_name, cam, layout, start.patterns, start.bit_depth,
                          start.scene or {"name": "orange"}, sensor, truth, progress=progress,
                          exposures=None if p.get("auto_exposure") else [float(t) for t in p.get("exposures") or []])

    def capture(self, state, settled_monotonic: float, exposure_s: float | None = None, bracket: int = 0) -> Shot:
        # a triggered exposure starts when the LEDs have settled, or when the state reached us if that was later
        triggered = max(time.monotonic(), settled_monotonic)
        rig = getattr(self, "rig", None)
        if rig is None or rig.session != state.session:
            raise CaptureFailed(f"no SessionStart seen for session {state.session!r}")
        img = rig.photograph(state.step, state.attempt, state.pattern, state.polarization, state.levels,
                             exposure_s=exposure_s, bracket=bracket)
        s = rig.sensor
        exposure = s.exposure_s if exposure_s is None else exposure_s
        if self.params.get("realtime"):
            # a triggered sensor: this bracket's exposure follows the previous ones, then the readout
            self._exposed_until = max(triggered, getattr(self, "_exposed_until", 0.0)) + exposure
            ready = self._exposed_until + self.params.get("readout_s", 0.0)
            if time.monotonic() > ready:
                self.late_frames = getattr(self, "late_frames", 0) + 1  # computing took longer than the sensor
            else:
                sleep_until(ready)
        else:  # no time for the exposure, but the lights take theirs: not photographed before they settled
            sleep_until(settled_monotonic)
        return Shot(img, exposure, s.gain, s.black_level, s.white_level, s.bit_depth, time.time_ns(), s.noise_model(),
                    s.radiance_scale)

    def dark_frame(self) -> np.ndarray:
        rig = getattr(self, "rig", None)
        if rig is None:
            raise CaptureFailed("no session prepared")
        return rig.dark_frame()

    def geometry(self):
        cam = self.believed_camera()
        return cam.K, cam.pose


# ---------------------------------------------------------------- opencv


def parse_source(source: str):
    """("index", int) | ("sequence", [files]) | ("stream", path-or-url)."""
    if source.strip().isdigit():
        return "index", int(source)
    if any(c in source for c in "*?["):
        files = sorted(glob.glob(source))
        if not files:
            raise CameraUnavailable(f"image sequence {source!r} matches no file")
        return "sequence", files
    if os.path.isdir(source):
        files = sorted(f for ext in ("png", "tif", "tiff", "exr", "jpg") for f in glob.glob(os.path.join(source, f"*.{ext}")))
        if not files:
            raise CameraUnavailable(f"folder {source!r} holds no images")
        return "sequence", files
    if not source.startswith(("rtsp:", "http:", "https:")) and not os.path.exists(source):
        raise CameraUnavailable(f"OpenCV source {source!r} does not exist (give a device index, a /dev/video path, "
                                f"a video file or an image-sequence glob)")
    return "stream", source


class OpenCVBackend(CameraBackend):
    """cv2.VideoCapture devices and files, or an image sequence.

    Live devices run a grab thread stamping each frame with the host clock;
    ``capture`` skips frames whose exposure started (grab time minus
    ``frame_latency_s``) before the lights settled. Files and sequences are
    taken in order, one frame per light state.

    Pixel formats: OpenCV converts everything to 8-bit BGR unless asked not
    to. Videos and devices are opened with that conversion off, so 16-bit
    data (a gray16 FFV1 video; a V4L2 device asked for ``pixel_format: Y16``
    or ``Y10``) arrives as it is, linear. 8-bit data (every UVC webcam's
    MJPEG/YUYV) is ``unknown``: gamma-encoded unless shown otherwise, usable
    only through a measured response curve (``response_curve``).
    """

    name = "opencv"

    def open(self) -> dict:
        import cv2
        p = self.params
        kind, what = parse_source(p["source"])
        self.kind = kind
        self.files = what if kind == "sequence" else None
        self.next_index = 0
        self.cap = None
        self.frames: deque = deque(maxlen=8)
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self.thread = None
        if kind == "sequence":
            return {"source": p["source"], "frames": len(self.files)}
        self.live = kind == "index" or str(what).startswith("/dev/")
        api = cv2.CAP_V4L2 if self.live else cv2.CAP_ANY
        cap = cv2.VideoCapture(what, api)
        if not cap.isOpened():
            raise CameraUnavailable(f"OpenCV cannot open {p['source']!r} (no such camera, busy, or unsupported)")
        if self.live:
            if p["pixel_format"]:
                cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*p["pixel_format"].ljust(4)[:4]))
            if p["width"]:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, p["width"])
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, p["height"])
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 0.25)  # V4L2: 0.25 = manual
            if p["device_exposure"] >= 0:
                cap.set(cv2.CAP_PROP_EXPOSURE, p["device_exposure"])
            if p["device_gain"] >= 0:
                cap.set(cv2.CAP_PROP_GAIN, p["device_gain"])
        if not self.live or p["pixel_format"]:
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # the data as stored: 16-bit stays 16-bit
        self.cap = cap
        if self.live:
            self.thread = threading.Thread(target=self._grab_loop, daemon=True)
            self.thread.start()
        return {"source": p["source"], "backend": cap.getBackendName(), "live": self.live}

    def _grab_loop(self):
        while not self.stop.is_set():
            ok, frame = self.cap.read()
            t = time.monotonic()
            if not ok:
                with self.cond:
                    self.frames.append((t, None))
                    self.cond.notify_all()
                time.sleep(0.05)
                continue
            with self.cond:
                self.frames.append((t, frame))
                self.cond.notify_all()

    def _convert(self, frame) -> np.ndarray:
        """Colour order and raw-format buffers: a (1, w h 2) uint8 buffer of a Y16/Y10 device is a uint16 image."""
        import cv2
        p = self.params
        if frame.dtype == np.uint8 and frame.ndim == 2 and frame.shape[0] == 1 and p["width"] and p["height"] \
                and frame.size == p["width"] * p["height"] * 2:
            frame = frame.view("<u2").reshape(p["height"], p["width"])
        if frame.ndim == 3 and frame.shape[2] == 4:
            frame = frame[..., :3]
        if frame.ndim == 3 and frame.shape[2] == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        return np.ascontiguousarray(frame)

    def capture(self, state, settled_monotonic: float, exposure_s: float | None = None, bracket: int = 0) -> Shot:
        import cv2
        p = self.params
        if exposure_s is not None and exposure_s != p["exposure_s"]:
            raise CaptureFailed("the opencv backend takes one exposure per light state (set exposures: [] and "
                                "auto_exposure: false)")
        if self.kind == "sequence":
            if self.next_index >= len(self.files):
                raise CaptureFailed(f"image sequence ended after {len(self.files)} frames")
            path = self.files[self.next_index]
            img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
            self.next_index += 1
            if img is None:
                raise CaptureFailed(f"cannot read image {path}")
            frame = img
        elif not self.live:
            ok, frame = self.cap.read()
            if not ok:
                raise CaptureFailed("video file ended")
        else:
            deadline = time.monotonic() + p["capture_timeout_s"]
            frame = None
            with self.cond:
                while frame is None:
                    while self.frames:
                        t, f = self.frames.popleft()
                        if f is not None and t - p["frame_latency_s"] >= settled_monotonic:
                            frame = f
                            break
                    if frame is None:
                        left = deadline - time.monotonic()
                        if left <= 0:
                            raise CaptureFailed(f"no frame exposed after the lights settled within "
                                                f"{p['capture_timeout_s']} s")
                        self.cond.wait(left)
        img = self._convert(frame)
        if img.dtype not in (np.uint8, np.uint16):
            img = img.astype(np.float32)
        if img.dtype == np.uint8:
            bits = 8
        elif img.dtype == np.uint16:
            bits = {"Y10": 10, "Y12": 12}.get(p["pixel_format"], 16)
        else:
            bits = 32
        white = float((1 << bits) - 1) if bits <= 16 else float(np.finfo(np.float32).max)
        linearity = "linear" if img.dtype != np.uint8 else "nonlinear"  # 8-bit OpenCV data: response unknown
        return Shot(img, p["exposure_s"], p["gain"], p["black_level"], white, bits, time.time_ns(), {},
                    p["radiance_scale"], linearity)

    def dark_frame(self) -> np.ndarray:
        if not getattr(self, "live", False):
            raise CaptureFailed("a video or image sequence has no dark frame: give black_level explicitly")
        with self.cond:
            self.frames.clear()
            self.cond.wait(self.params["capture_timeout_s"])
            if not self.frames or self.frames[-1][1] is None:
                raise CaptureFailed("no frame for the dark frame")
            return self._convert(self.frames[-1][1])

    def close(self):
        if getattr(self, "thread", None) is not None:
            self.stop.set()
            self.thread.join(1.0)
        if getattr(self, "cap", None) is not None:
            self.cap.release()


# ---------------------------------------------------------------- depthai


def depthai_shot(msg, params: dict, dai) -> Shot:
    """A Shot from a depthai ImgFrame: raw (RAW10/RAW12 packed Bayer or mono) unpacked and binned, exact and
    linear; or the ISP's 8-bit output (tone-mapped: nonlinear). Pure but for reading the frame."""
    from .raw import bayer_bin, unpack_raw10, unpack_raw12
    kind = msg.getType()
    width, height = msg.getWidth(), msg.getHeight()
    exposure = msg.getExposureTime().total_seconds()
    gain = msg.getSensitivity() / 100.0
    if kind in (dai.ImgFrame.Type.RAW10, dai.ImgFrame.Type.RAW12):
        bits = 10 if kind == dai.ImgFrame.Type.RAW10 else 12
        unpack = unpack_raw10 if bits == 10 else unpack_raw12
        mosaic = unpack(msg.getData(), width, height, msg.getStride())
        white = (1 << bits) - 1
        black = params["black_level"]
        if params["bayer"] == "mono":
            img, white_level, black_level = mosaic, float(white), black
        else:
            img = bayer_bin(mosaic, params["bayer"], white)
            white_level, black_level = 2.0 * white, 2.0 * black
        return Shot(img, exposure, gain, black_level, white_level, bits, 0, {}, params["radiance_scale"], "linear")
    img = np.ascontiguousarray(msg.getCvFrame())
    if img.ndim == 3:
        img = img[..., ::-1].copy()  # BGR -> RGB
    return Shot(img, exposure, gain, params["black_level"], 255.0, 8, 0, {}, params["radiance_scale"], "nonlinear")


class DepthAIBackend(CameraBackend):
    """Luxonis OAK through the depthai v3 API: the Camera node's raw output by default.

    ``depthai_output: raw`` (default) captures the sensor's packed RAW10/RAW12
    Bayer data, unpacks it to 16 bits and bins each 2 x 2 Bayer cell (half the
    resolution in each direction; ``raw.py``): linear values with the sensor's
    black level (``black_level``, in raw DN, or -1 to measure it from a dark
    frame; the Frame carries it binned). ``depthai_output: isp`` publishes
    the ISP's 8-bit tone-mapped output, which is nonlinear: it is warned and
    its maps are flagged unless a response curve is given.

    ``open`` lists devices with ``dai.Device.getAllAvailableDevices()`` first
    and fails at once when there is none (instead of depthai's 10 s search).
    Exposure and ISO are manual; each frame's own exposure and sensitivity go
    into the Frame. Frames are stamped at the start of exposure on the host's
    steady clock (``CameraExposureOffset.START``), so the first frame exposed
    after the lights settled is chosen exactly; a changed exposure (an HDR
    bracket) is waited for on the frames' own metadata.
    """

    name = "depthai"

    def open(self) -> dict:
        try:
            import depthai as dai
        except ImportError as exc:  # pragma: no cover - depthai is a dependency
            raise CameraUnavailable(f"depthai is not installed: {exc}") from None
        p = self.params
        t0 = time.monotonic()
        devices = dai.Device.getAllAvailableDevices()
        if not devices:
            raise CameraUnavailable(f"no Luxonis OAK device found (depthai {dai.__version__}, searched "
                                    f"{time.monotonic() - t0:.1f} s): check the USB cable and power, and that this "
                                    f"user may access the device (udev rules)")
        info = devices[0]
        if p["device_id"]:
            match = [d for d in devices if p["device_id"] in (d.getDeviceId(), d.name)]
            if not match:
                raise CameraUnavailable(f"OAK {p['device_id']!r} not found; available: "
                                        f"{', '.join(d.getDeviceId() for d in devices)}")
            info = match[0]
        self.dai = dai
        self.device = dai.Device(info)
        self.pipeline = dai.Pipeline(self.device)
        socket = getattr(dai.CameraBoardSocket, p["socket"])
        cam = self.pipeline.create(dai.node.Camera).build(socket)
        if p["depthai_output"] == "raw":
            cam.requestFullResolutionOutput()  # sets the sensor mode the raw output delivers
            self.queue = cam.raw.createOutputQueue(maxSize=8, blocking=False)
        else:
            kind = dai.ImgFrame.Type.GRAY8 if p["mono"] else dai.ImgFrame.Type.RGB888i
            self.queue = cam.requestOutput((p["width"], p["height"]), kind, fps=p["fps"]).createOutputQueue(
                maxSize=8, blocking=False)
        self.control = cam.inputControl.createInputQueue()
        self.pipeline.start()
        self.exposure_s = None
        self._set_exposure(p["exposure_s"])
        return {"device": info.getDeviceId(), "name": info.name, "output": p["depthai_output"]}

    def _set_exposure(self, exposure_s: float) -> None:
        if exposure_s == self.exposure_s:
            return
        p = self.params
        ctrl = self.dai.CameraControl()
        ctrl.setManualExposure(int(round(exposure_s * 1e6)), int(p["iso"]))
        ctrl.setManualWhiteBalance(int(p["white_balance_k"]))
        self.control.send(ctrl)
        self.exposure_s = exposure_s

    def capture(self, state, settled_monotonic: float, exposure_s: float | None = None, bracket: int = 0) -> Shot:
        p = self.params
        want = p["exposure_s"] if exposure_s is None else exposure_s
        self._set_exposure(want)
        offset = self.dai.CameraExposureOffset.START
        deadline = time.monotonic() + p["capture_timeout_s"]
        while time.monotonic() < deadline:
            try:
                msg = self.queue.tryGet()
            except RuntimeError as exc:  # depthai raises when the device goes away
                raise CameraUnavailable(f"the OAK was disconnected: {exc}") from None
            if msg is None:
                time.sleep(0.002)
                continue
            start = msg.getTimestamp(offset).total_seconds()  # host steady clock == time.monotonic()
            if start < settled_monotonic:
                continue  # exposed (partly) before the lights settled
            if abs(msg.getExposureTime().total_seconds() - want) > max(20e-6, 0.01 * want):
                continue  # the new exposure has not reached the sensor yet
            shot = depthai_shot(msg, p, self.dai)
            shot.capture_ns = time.time_ns() - int((time.monotonic() - start) * 1e9)
            return shot
        raise CaptureFailed(f"no OAK frame exposed at {want * 1e3:.3g} ms after the lights settled within "
                            f"{p['capture_timeout_s']} s")

    def dark_frame(self) -> np.ndarray:
        shot = self.capture(_NO_STATE, time.monotonic())
        return shot.image

    def close(self):
        if getattr(self, "pipeline", None) is not None:
            try:
                self.pipeline.stop()
            except Exception:  # noqa: BLE001
                pass
        if getattr(self, "device", None) is not None:
            try:
                self.device.close()
            except Exception:  # noqa: BLE001
                pass


class _NoState:
    """What a dark frame is taken for (no light state)."""
    session, step, attempt = "", -1, 0


_NO_STATE = _NoState()


# ---------------------------------------------------------------- pylon


BAYER_OF_PFNC = {"BayerRG": "RGGB", "BayerBG": "BGGR", "BayerGR": "GRBG", "BayerGB": "GBRG"}


class PylonBackend(CameraBackend):
    """Basler (and other GenICam) cameras through pypylon, the vendor's SDK.

    ``pixel_format`` Mono12 or Mono16 (linear), Mono8 (linear with gamma
    off, but 8 bits), or a Bayer raw format (``BayerRG12`` ...; binned 2 x 2
    like the OAK's, ``raw.py``). Exposure and gain are manual (gain in dB),
    gamma is set to 1. Each light state is photographed on a trigger:
    ``trigger: software`` (default) fires it once the lights have settled;
    ``trigger: line1`` waits for the frame the LED driver's sync output
    triggers on Line1 when the LEDs latch, the camera delaying its exposure
    by the session's ``settle_s`` (``TriggerDelay``). A camera that disappears
    mid-session (``RetrieveResult`` fails, the device is removed) makes the
    camera unavailable, like an unplugged OAK: the session aborts, saying why.

    Without hardware, pylon's camera emulation (``PYLON_CAMEMU=1`` in the
    environment) stands in; ``emulation_images`` then names a folder whose
    images it serves, one per trigger, in file-name order.
    """

    name = "pylon"

    def open(self) -> dict:
        try:
            from pypylon import genicam, pylon
        except ImportError as exc:
            raise CameraUnavailable(f"pypylon is not installed ({exc}): `pip install lightstage[pylon]`") from None
        p = self.params
        self.pylon, self.genicam = pylon, genicam
        t0 = time.monotonic()
        tl = pylon.TlFactory.GetInstance()
        devices = list(tl.EnumerateDevices())
        if not devices:
            raise CameraUnavailable(f"no Basler/GenICam camera found (pypylon, searched "
                                    f"{time.monotonic() - t0:.1f} s): check the cable, power and network; "
                                    f"PYLON_CAMEMU=1 gives an emulated camera")
        if p["device_id"]:
            devices = [d for d in devices if p["device_id"] in (d.GetSerialNumber(), d.GetFriendlyName())]
            if not devices:
                raise CameraUnavailable(f"camera {p['device_id']!r} not found")
        dev = devices[0]
        try:
            self.cam = pylon.InstantCamera(tl.CreateDevice(dev))
            self.cam.Open()
            self._configure()
            self.cam.StartGrabbing(pylon.GrabStrategy_OneByOne)
        except genicam.GenericException as exc:
            raise CameraUnavailable(f"cannot set up {dev.GetFriendlyName()}: {exc}") from None
        self.exposure_s = p["exposure_s"]
        return {"camera": dev.GetFriendlyName(), "serial": dev.GetSerialNumber(), "pixel_format": self.format}

    def _configure(self) -> None:
        p, c = self.params, self.cam
        self.format = p["pixel_format"] or "Mono12"
        if self.format not in c.PixelFormat.Symbolics:
            raise CameraUnavailable(f"pixel format {self.format} not offered (offered: {', '.join(c.PixelFormat.Symbolics)})")
        c.PixelFormat.Value = self.format
        if p["width"] and p["height"]:
            c.Width.Value, c.Height.Value = p["width"], p["height"]
        for name, value in (("ExposureAuto", "Off"), ("GainAuto", "Off")):
            if hasattr(c, name):
                getattr(c, name).Value = value
        self._feature("ExposureTime", "ExposureTimeAbs").Value = p["exposure_s"] * 1e6
        if p["gain_db"] >= 0:
            self._feature("Gain", "GainAbs").Value = p["gain_db"]
        if hasattr(c, "Gamma"):
            try:
                c.Gamma.Value = 1.0
            except self.genicam.GenericException:
                pass
        c.TriggerSelector.Value = "FrameStart"
        c.TriggerMode.Value = "On"
        c.TriggerSource.Value = "Software" if p["trigger"] == "software" else "Line1"
        if p["emulation_images"]:
            if not hasattr(c, "ImageFilename"):
                raise CameraUnavailable("emulation_images is only for pylon's emulated cameras (PYLON_CAMEMU)")
            c.TestImageSelector.Value = "Off"
            c.ImageFileMode.Value = "On"
            c.ImageFilename.Value = p["emulation_images"]
        self.bits = int("".join(ch for ch in self.format[-2:] if ch.isdigit()) or 8)
        self.gain_factor = 10 ** (self._feature("Gain", "GainAbs").Value / 20)  # dB -> the Frame's factor

    def begin_session(self, start, progress=None) -> None:
        if self.params["trigger"] != "line1":
            return  # a software trigger waits for the settled lights itself
        delay_us = start.settle_s * 1e6
        feature = next((getattr(self.cam, n) for n in ("TriggerDelay", "TriggerDelayAbs")
                        if hasattr(self.cam, n) and self.genicam.IsWritable(getattr(self.cam, n))), None)
        if feature is None:
            if delay_us > 0:
                raise CaptureFailed(f"the camera cannot delay its hardware trigger (no TriggerDelay) by the "
                                    f"session's settle time {start.settle_s * 1e3:g} ms: use trigger: software")
            return
        if delay_us > feature.Max:
            raise CaptureFailed(f"the session's settle time {start.settle_s * 1e3:g} ms exceeds the camera's "
                                f"longest trigger delay {feature.Max / 1e3:g} ms")
        feature.Value = delay_us  # the pulse comes at the latch: the exposure starts when the LEDs have settled

    def image_size(self) -> tuple[int, int]:
        p, cam = self.params, getattr(self, "cam", None)
        if (p["width"] and p["height"]) or cam is None:
            return p["width"], p["height"]
        w, h = cam.Width.Value, cam.Height.Value
        return (w // 2, h // 2) if self.format.startswith("Bayer") else (w, h)

    def _feature(self, *names):
        for n in names:
            if hasattr(self.cam, n):
                return getattr(self.cam, n)
        raise CameraUnavailable(f"the camera has none of {names}")

    def capture(self, state, settled_monotonic: float, exposure_s: float | None = None, bracket: int = 0) -> Shot:
        from .raw import bayer_bin
        p, pylon = self.params, self.pylon
        want = p["exposure_s"] if exposure_s is None else exposure_s
        timeout_ms = int(p["capture_timeout_s"] * 1000)
        try:
            if want != self.exposure_s:
                self._feature("ExposureTime", "ExposureTimeAbs").Value = want * 1e6
                self.exposure_s = want
            if p["trigger"] == "software":
                self.cam.WaitForFrameTriggerReady(timeout_ms, pylon.TimeoutHandling_ThrowException)
                sleep_until(settled_monotonic)
                t_trigger = time.monotonic()
                self.cam.ExecuteSoftwareTrigger()
            else:
                t_trigger = settled_monotonic  # the latch's pulse, delayed on the camera by settle_s
            result = self.cam.RetrieveResult(timeout_ms, pylon.TimeoutHandling_Return)
        except self.genicam.GenericException as exc:
            if self.cam.IsCameraDeviceRemoved():
                raise CameraUnavailable(f"the camera was disconnected: {exc}") from None
            raise CaptureFailed(f"capture failed: {exc}") from None
        if result is None or not result.IsValid():
            if self.cam.IsCameraDeviceRemoved():
                raise CameraUnavailable("the camera was disconnected")
            raise CaptureFailed(f"no frame within {p['capture_timeout_s']} s of the trigger")
        try:
            if not result.GrabSucceeded():
                raise CaptureFailed(f"grab failed: {result.GetErrorDescription()}")
            img = np.array(result.Array)  # copy: the grab buffer goes back to pylon
        finally:
            result.Release()
        if t_trigger < settled_monotonic:
            raise CaptureFailed("the frame was triggered before the lights settled")
        white = (1 << self.bits) - 1
        black = p["black_level"]
        if self.format.startswith("Bayer"):
            img = bayer_bin(img, BAYER_OF_PFNC[self.format[:7]], white)
            white, black = 2 * white, 2 * black
        linearity = "linear"  # raw or Mono data with gamma 1: a machine-vision camera is linear
        wall = time.time_ns() - int((time.monotonic() - t_trigger) * 1e9)
        return Shot(img, want, self.gain_factor, black, float(white), self.bits, wall, {}, p["radiance_scale"],
                    linearity)

    def dark_frame(self) -> np.ndarray:
        return self.capture(_NO_STATE, 0.0).image

    def close(self):
        cam = getattr(self, "cam", None)
        if cam is not None:
            try:
                cam.StopGrabbing()
                cam.Close()
            except Exception:  # noqa: BLE001 - closing a vanished camera
                pass


BACKENDS = {"sim": SimBackend, "opencv": OpenCVBackend, "depthai": DepthAIBackend, "pylon": PylonBackend}
