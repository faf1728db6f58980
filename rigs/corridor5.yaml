# Corridor rig with INCOMPLETE overlap: 5 cameras side by side on a 2.6 m bar along a
# wall, 0.65 m apart, all looking across the corridor (the same way, each turned 0.5 deg
# more towards the reference's side than the one before: gently converging), each seeing
# part of a long working volume 1.2-3.6 m away. The sensor's number is its place on the
# bar (0 at the left end, seen from behind). Neighbours share much of their views
# (~40 % of each one's volume), next-but-one neighbours a little, rgb0 and depth3 almost
# nothing, and the two ends (rgb0, mono4) NEVER see the ball together: their views stop
# ~0.15 m apart at the 3.6 m end of the working range, so no ball of any size is in both.
# rgb0, the left end, is the reference: depth3 and mono4 have no direct overlap with it
# and must be chained through the middle of the bar.
# Lenses are narrow (HFOV ~35 deg, fx = 1000 px at 640 px wide); depth3 is a narrow-lens
# structured-light depth camera. The simulator's default walk on this rig is a sweep
# along the bar through every camera's view (capture/trajectory.py: a rig without a
# view common to every camera), so that every neighbouring pair shares many frames.
# Frames: OpenCV optical frames (x right, y down, z forward), metres, degrees by name.
name: corridor5
reference: rgb0
ball: {radius_m: 0.12, colour_hint_rgb: [255, 110, 0]}
sensors:
  - name: rgb0          # left end, reference
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[1000.0, 0.0, 319.5], [0.0, 1000.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.05, 0.02, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.2, 3.6]
    ref_from_sensor: {t_m: [0.0, 0.0, 0.0], rpy_deg: [0.0, 0.0, 0.0]}
    source: {type: sim}
  - name: mono1
    modality: mono
    resolution: [752, 480]
    camera_matrix: [[1175.0, 0.0, 375.5], [0.0, 1175.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.2, 3.6]
    ref_from_sensor: {t_m: [0.65, 0.02, -0.01], rpy_deg: [0.4, -0.5, -0.3]}
    source: {type: sim}
  - name: rgb2          # middle
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[1000.0, 0.0, 319.5], [0.0, 1000.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.04, 0.01, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.2, 3.6]
    ref_from_sensor: {t_m: [1.30, -0.01, 0.02], rpy_deg: [-0.3, -1.0, 0.2]}
    source: {type: sim}
  - name: depth3
    modality: depth
    resolution: [640, 480]
    camera_matrix: [[1000.0, 0.0, 319.5], [0.0, 1000.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: none
    frame_rate_hz: 30
    working_range_m: [1.2, 3.6]
    ref_from_sensor: {t_m: [1.95, 0.03, 0.0], rpy_deg: [0.5, -1.5, -0.4]}
    source: {type: sim}
  - name: mono4         # right end
    modality: mono
    resolution: [752, 480]
    camera_matrix: [[1175.0, 0.0, 375.5], [0.0, 1175.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.2, 3.6]
    ref_from_sensor: {t_m: [2.60, 0.0, -0.02], rpy_deg: [-0.2, -2.0, 0.3]}
    source: {type: sim}
