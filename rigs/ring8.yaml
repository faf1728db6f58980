# Ring of 8 cameras around a room (the issue's third preset): 8 colour cameras on a
# circle of radius 3 m, 1.3 m above the floor, all looking level at the circle's centre,
# 45 degrees apart. cam0 is the reference; the common volume is the middle of the room.
# Frames: OpenCV optical frames (x right, y down, z forward), metres. Poses generated
# from that geometry (ref_from_sensor = inv(world_from_cam0) @ world_from_camI).
name: ring8
reference: cam0
ball: {radius_m: 0.12, colour_hint_rgb: [255, 110, 0]}
sensors:
  - name: cam0
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 7.0]
    ref_from_sensor: {t_m: [0.0, 0.0, 0.0], quat_xyzw: [0.0, 0.0, 0.0, 1.0]}
    source: {type: sim}
  - name: cam1
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 7.0]
    ref_from_sensor: {t_m: [2.12132034356, 0.0, 0.87867965644], quat_xyzw: [0.0, -0.3826834323650898, 0.0, 0.9238795325112868]}
    source: {type: sim}
  - name: cam2
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 7.0]
    ref_from_sensor: {t_m: [3.0, 0.0, 3.0], quat_xyzw: [0.0, -0.7071067811865476, 0.0, 0.7071067811865476]}
    source: {type: sim}
  - name: cam3
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 7.0]
    ref_from_sensor: {t_m: [2.12132034356, 0.0, 5.12132034356], quat_xyzw: [0.0, -0.9238795325112867, 0.0, 0.3826834323650898]}
    source: {type: sim}
  - name: cam4
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 7.0]
    ref_from_sensor: {t_m: [0.0, 0.0, 6.0], quat_xyzw: [0.0, -1.0, 0.0, 0.0]}
    source: {type: sim}
  - name: cam5
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 7.0]
    ref_from_sensor: {t_m: [-2.12132034356, 0.0, 5.12132034356], quat_xyzw: [0.0, 0.9238795325112868, 0.0, 0.3826834323650898]}
    source: {type: sim}
  - name: cam6
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 7.0]
    ref_from_sensor: {t_m: [-3.0, 0.0, 3.0], quat_xyzw: [0.0, 0.7071067811865477, 0.0, 0.7071067811865475]}
    source: {type: sim}
  - name: cam7
    modality: rgb
    resolution: [640, 480]
    camera_matrix: [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.06, 0.03, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [0.8, 7.0]
    ref_from_sensor: {t_m: [-2.12132034356, 0.0, 0.87867965644], quat_xyzw: [0.0, 0.3826834323650899, 0.0, 0.9238795325112867]}
    source: {type: sim}
