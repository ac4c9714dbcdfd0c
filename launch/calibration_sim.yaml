# A simulated rig that is not the one on paper, to calibrate: two cameras, a recorder.
# The cameras render the world of `truth` (a perturbed rig: LEDs moved, gains off, dead LEDs, lens
# distortion, leaky polarizers); every node believes `rig`. What `lightstage demo calibration` runs:
#   lightstage calibrate init rig.yaml --camera cam0 --eye 0,0,1 --camera cam1 --eye -0.35,0.1,0.94
#   lightstage launch calibration_sim rig:=rig.yaml truth:=truth.yaml
#   lightstage calibrate cameras rig.yaml --graph ...      (then relaunch: the nodes read the rig at start)
args:
  rig: {default: "", type: str, help: "the rig file the nodes believe (lightstage calibrate init)"}
  truth: {default: "", type: str, help: "the rig file of the simulated world (nodes/camera/sim/perturb.py)"}
  scene: {default: fixture, type: str, help: "simulator scene of sessions that name none"}
  pattern_set: {default: isotropic, type: str, help: "the pattern set of ordinary sessions"}
  supersample: {default: 3, type: int, help: "rays per pixel along each axis (sub-pixel targets)"}
  noise: {default: true, type: bool, help: "the simulated sensor's shot and read noise"}
  output_dir: {default: captures, type: str, help: "maps"}
  recordings: {default: recordings, type: str, help: "where the recorder writes"}
nodes:
  - name: lights
    type: light_controller
    required: true
    params:
      backend: sim
      rig: $(arg rig)
      pattern_set: $(arg pattern_set)
      cameras: [cam0, cam1]
      scene: {name: $(arg scene)}
      ready_timeout_s: 900  # the simulated cameras render a session's photographs before they are ready
      frame_timeout_s: 300  # ... or, for long sessions, each when it is taken (all 156 LEDs at 3 x 3 rays a pixel)
  - name: cam0
    type: camera
    params: {backend: sim, rig: $(arg rig), truth: $(arg truth), supersample: $(arg supersample),
             noise: $(arg noise), exposures: [0.05, 0.0025]}  # a chrome highlight clips 20x over the white ball
  - name: cam1
    type: camera
    params: {backend: sim, rig: $(arg rig), truth: $(arg truth), supersample: $(arg supersample),
             noise: $(arg noise), exposures: [0.05, 0.0025]}  # a chrome highlight clips 20x over the white ball
  - name: separator
    type: separator
  - name: roughness
    type: roughness
    params: {output_dir: $(arg output_dir), rig: $(arg rig)}
  - name: recorder
    type: recorder
    params: {output_dir: $(arg recordings)}
