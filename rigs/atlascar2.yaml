# ATLASCAR2-like car rig: the four sensors of Santos et al. 2020, section 4, eq. 17.
# The paper gives poses in the car frame (x forward, y left, z up) with the yaw
# of sensors 1 and 2 = +/-35 deg. Here every frame is an OpenCV optical frame
# (x right, y down, z forward), so eq. 17 is rewritten in the reference camera's
# optical frame: optical = (-y_car, -z_car, x_car); yaw about z_car becomes a
# rotation about -y_optical. Sensor names keep the paper's indices F0..F3.
name: atlascar2
reference: s0
ball: {radius_m: 0.3, colour_hint_rgb: [255, 110, 0]}
sensors:
  - name: s0            # F0, reference: front camera
    modality: rgb
    resolution: [1280, 720]
    camera_matrix: [[1000.0, 0.0, 639.5], [0.0, 1000.0, 359.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.05, 0.02, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [2.0, 15.0]
    ref_from_sensor: {t_m: [0.0, 0.0, 0.0], rpy_deg: [0.0, 0.0, 0.0]}
    source: {type: sim}
  - name: s1            # F1: {x=-0.05, y=-1, z=0.25, phi=35 deg} in the car frame
    modality: rgb
    resolution: [1280, 720]
    camera_matrix: [[1000.0, 0.0, 639.5], [0.0, 1000.0, 359.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.05, 0.02, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [2.0, 15.0]
    ref_from_sensor: {t_m: [1.0, -0.25, -0.05], rpy_deg: [0.0, -35.0, 0.0]}
    source: {type: sim}
  - name: s2            # F2: {x=-0.05, y=1, z=0.25, phi=-35 deg} in the car frame
    modality: rgb
    resolution: [1280, 720]
    camera_matrix: [[1000.0, 0.0, 639.5], [0.0, 1000.0, 359.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.05, 0.02, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [2.0, 15.0]
    ref_from_sensor: {t_m: [-1.0, -0.25, -0.05], rpy_deg: [0.0, 35.0, 0.0]}
    source: {type: sim}
  - name: s3            # F3: {x=-0.02, y=0, z=0.5, 0, 0, 0} in the car frame (a depth sensor here)
    modality: depth
    resolution: [640, 480]
    camera_matrix: [[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: none
    frame_rate_hz: 30
    working_range_m: [0.5, 8.0]
    ref_from_sensor: {t_m: [0.0, -0.5, -0.02], rpy_deg: [0.0, 0.0, 0.0]}
    source: {type: sim}
