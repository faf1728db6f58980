# lab4 (rigs/lab4.yaml: Santos et al. 2020, section 5, Figure 10) with its depth camera A
# declared as what such a camera usually is: an RGB-D camera whose depth stream is
# registered to its colour stream (one pinhole, one pose). The sensor "rgbd" has a colour
# stream on /rgbd/image and a depth stream on /rgbd/depth; detection fuses the colour
# circle's bearing with the depth sphere fit on the pixels inside it (docs/rgbd.md), and
# the calibration treats it as a depth sensor. Everything else is lab4's: the RGB camera D
# is the reference; the working volume is 2.5-5.5 m in front of it (mean range about 4 m).
# Frames: OpenCV optical frames (x right, y down, z forward), metres, degrees by name.
name: lab4_rgbd
reference: rgb
ball: {radius_m: 0.12, colour_hint_rgb: [255, 110, 0]}
sensors:
  - name: rgb           # D
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[540.0, 0.0, 319.5], [0.0, 540.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [0.08, -0.15, 0.0005, -0.0003, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 6.0]
    ref_from_sensor: {t_m: [0.0, 0.0, 0.0], rpy_deg: [0.0, 0.0, 0.0]}
    source: {type: sim}
  - name: mono          # C
    modality: mono
    resolution: [752, 480]
    camera_matrix: [[620.0, 0.0, 375.5], [0.0, 620.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.12, 0.05, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 6.0]
    ref_from_sensor: {t_m: [0.45, 0.05, 0.10], rpy_deg: [2.0, -12.0, 1.5]}
    source: {type: sim}
  - name: ir            # B
    modality: ir
    resolution: [320, 256]
    camera_matrix: [[300.0, 0.0, 159.5], [0.0, 300.0, 127.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.2, 0.08, 0.0, 0.0, 0.0]
    frame_rate_hz: 25
    working_range_m: [0.8, 6.0]
    ref_from_sensor: {t_m: [-0.50, -0.10, 0.15], rpy_deg: [-3.0, 13.0, -2.0]}
    source: {type: sim}
  - name: rgbd          # A: colour + registered depth
    modality: rgbd
    resolution: [640, 480]
    camera_matrix: [[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: none
    frame_rate_hz: 30
    working_range_m: [0.5, 5.0]
    ref_from_sensor: {t_m: [0.95, -0.35, 0.35], rpy_deg: [-6.0, -22.0, 3.0]}
    source: {type: sim}
