# Simulated lights with an OpenCV camera: a UVC/V4L2 device, a video file or an image sequence.
#   lightstage launch opencv_capture source:=0                      # first UVC camera
#   lightstage launch opencv_capture source:=session.mkv            # frames in capture order
#   lightstage launch opencv_capture source:="frames/*.png" light_backend:=serial serial_port:=/dev/ttyACM0
# Give the camera's calibration (intrinsics, pose) for meaningful normals.
# 8-bit data (every UVC webcam) is not linear: without a measured response curve its maps are flagged and
# never valid. `response_curve:=curve.json` (lightstage calibrate response), `pixel_format:=Y16` for a
# camera that offers 16-bit raw, or `linearity:=linear` for an 8-bit camera you know to be linear.
args:
  source: {default: "0", type: str, help: "device index, /dev/video path, video file or image glob"}
  light_backend: {default: sim, type: str, help: "sim, serial or dmx"}
  serial_port: {default: "", type: str}
  output_dir: {default: captures, type: str}
  width: {default: 640, type: int}
  height: {default: 480, type: int}
  exposure_s: {default: 0.02, type: float, help: "exposure the frames were taken with"}
  response_curve: {default: "", type: str, help: "response curve of an 8-bit camera"}
  pixel_format: {default: "", type: str, help: "V4L2 format to ask for: Y16, Y10 (empty: the device's)"}
  linearity: {default: auto, type: str, help: "auto, linear or nonlinear"}
nodes:
  - name: lights
    type: light_controller
    required: true
    params:
      backend: $(arg light_backend)
      serial_port: $(arg serial_port)
      cameras: [cam0]
      settle_s: 0.05
  - name: cam0
    type: camera
    params:
      backend: opencv
      source: $(arg source)
      width: $(arg width)
      height: $(arg height)
      exposure_s: $(arg exposure_s)
      response_curve: $(arg response_curve)
      pixel_format: $(arg pixel_format)
      linearity: $(arg linearity)
      black_level: 0.0
      radiance_scale: 0.0
  - name: separator
    type: separator
  - name: roughness
    type: roughness
    params: {output_dir: $(arg output_dir)}
