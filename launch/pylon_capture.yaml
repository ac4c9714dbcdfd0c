# A Basler (or other GenICam) machine-vision camera through pypylon, with the serial LED driver.
#   lightstage launch pylon_capture serial:=40123456 pixel_format:=Mono12 exposure_s:=0.02
#   lightstage launch pylon_capture trigger:=line1       # the LED driver's sync output on the camera's Line1
#   PYLON_CAMEMU=1 lightstage launch pylon_capture light_backend:=sim   # pylon's emulated camera
# Mono12/Mono16 and Bayer raw formats are linear (Bayer data is binned 2x2 like the OAK's); Mono8 is
# linear too with gamma 1 (set here), but 8 bits. The black level is measured from a dark frame.
args:
  light_backend: {default: serial, type: str, help: "sim, serial or dmx"}
  serial_port: {default: /dev/ttyACM0, type: str}
  serial: {default: "", type: str, help: "camera serial number (empty: the first camera found)"}
  pixel_format: {default: Mono12, type: str, help: "Mono12, Mono16, Mono8, BayerRG12, ..."}
  trigger: {default: software, type: str, help: "software or line1"}
  exposure_s: {default: 0.02, type: float}
  gain_db: {default: 0.0, type: float}
  output_dir: {default: captures, type: str}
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
      backend: pylon
      device_id: $(arg serial)
      pixel_format: $(arg pixel_format)
      trigger: $(arg trigger)
      exposure_s: $(arg exposure_s)
      gain_db: $(arg gain_db)
      black_level: -1.0
      radiance_scale: 0.0
      width: 0
      height: 0
  - name: separator
    type: separator
  - name: roughness
    type: roughness
    params: {output_dir: $(arg output_dir)}
