# A Luxonis OAK camera (depthai v3) with the serial LED driver.
#   lightstage launch oak_capture serial_port:=/dev/ttyACM0 exposure_s:=0.01 iso:=200
# The camera captures the sensor's raw output (packed RAW10/RAW12 Bayer), unpacked and 2x2-binned:
# linear, half resolution, the black level measured from a dark frame before each session.
# `output:=isp` takes the ISP's 8-bit tone-mapped output instead (nonlinear: its maps are flagged).
# HDR: `cam0.exposures:=[0.01,0.0025]` (fixed set) or `cam0.auto_exposure:=true`.
# Without an OAK attached the camera reports "no Luxonis OAK device found" within seconds and
# every session aborts with that message; the rest of the graph keeps running.
args:
  light_backend: {default: serial, type: str, help: "sim, serial or dmx"}
  serial_port: {default: /dev/ttyACM0, type: str}
  output_dir: {default: captures, type: str}
  exposure_s: {default: 0.01, type: float}
  iso: {default: 100, type: int}
  white_balance_k: {default: 5500, type: int}
  width: {default: 1920, type: int, help: "isp output size (raw is the sensor's)"}
  height: {default: 1080, type: int}
  output: {default: raw, type: str, help: "raw (linear) or isp (tone-mapped, flagged)"}
  bayer: {default: RGGB, type: str, help: "the sensor's colour filter order, or mono"}
nodes:
  - name: lights
    type: light_controller
    required: true
    params:
      backend: $(arg light_backend)
      serial_port: $(arg serial_port)
      cameras: [cam0]
      settle_s: 0.02
  - name: cam0
    type: camera
    params:
      backend: depthai
      width: $(arg width)
      height: $(arg height)
      exposure_s: $(arg exposure_s)
      iso: $(arg iso)
      white_balance_k: $(arg white_balance_k)
      depthai_output: $(arg output)
      bayer: $(arg bayer)
      black_level: -1.0
      radiance_scale: 0.0
  - name: separator
    type: separator
  - name: roughness
    type: roughness
    params: {output_dir: $(arg output_dir)}
