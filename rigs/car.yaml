# A car rig in the spirit of ATLASCAR2 (Santos et al. 2020, section 4): four cameras, one
# 3D LiDAR on the roof and two 2D LiDARs at the front corners, all calibrated together.
# The front camera is the reference. Frames: cameras use OpenCV optical frames (x right,
# y down, z forward); LiDARs the ROS frame (x forward, y left, z up): a level LiDAR
# looking forward has ref_from_sensor quat_xyzw [0.5, -0.5, 0.5, 0.5], one turned by
# yaw about its up axis the product with Rz(yaw). The 2D LiDARs scan horizontal
# planes 0.35 m above the front camera, turned 25 deg inwards. Metres, degrees by name.
name: car
reference: front
ball: {radius_m: 0.3, colour_hint_rgb: [255, 110, 0]}
sensors:
  - name: front           # reference: windscreen camera
    modality: rgb
    resolution: [1280, 720]
    camera_matrix: [[1000.0, 0.0, 639.5], [0.0, 1000.0, 359.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.05, 0.02, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.5, 7.0]
    ref_from_sensor: {t_m: [0.0, 0.0, 0.0], rpy_deg: [0.0, 0.0, 0.0]}
    source: {type: sim}
  - name: left            # left mirror camera, turned 20 deg inwards
    modality: rgb
    resolution: [1280, 720]
    camera_matrix: [[1000.0, 0.0, 639.5], [0.0, 1000.0, 359.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.05, 0.02, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.5, 12.0]
    ref_from_sensor: {t_m: [-1.0, 0.25, -0.5], rpy_deg: [0.0, 20.0, 0.0]}
    source: {type: sim}
  - name: right           # right mirror camera, turned 20 deg inwards
    modality: rgb
    resolution: [1280, 720]
    camera_matrix: [[1000.0, 0.0, 639.5], [0.0, 1000.0, 359.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.05, 0.02, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.5, 12.0]
    ref_from_sensor: {t_m: [1.0, 0.25, -0.5], rpy_deg: [0.0, -20.0, 0.0]}
    source: {type: sim}
  - name: thermal         # infrared camera in the grille
    modality: ir
    resolution: [640, 512]
    camera_matrix: [[620.0, 0.0, 319.5], [0.0, 620.0, 255.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.15, 0.05, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.5, 12.0]
    ref_from_sensor: {t_m: [0.3, 0.45, 0.6], rpy_deg: [-3.0, 2.0, 0.0]}
    source: {type: sim}
  - name: roof            # 64 beams, 40 deg vertical FOV, 1024 columns
    modality: lidar3d
    frame_rate_hz: 10
    lidar:
      beams: 64
      vertical_fov_deg: [-25.0, 15.0]
      columns: 1024
      range_noise_m: 0.02
      range_m: [0.5, 100.0]
      dropout: 0.02
    ref_from_sensor: {t_m: [0.0, -0.45, -0.8], quat_xyzw: [0.5, -0.5, 0.5, 0.5]}
    source: {type: sim}
  - name: corner_left     # 2D scanner, 270 deg at 0.5 deg (an LMS151-like sensor)
    modality: lidar2d
    frame_rate_hz: 25
    lidar:
      angle_range_deg: [-135.0, 135.0]
      angular_resolution_deg: 0.5
      range_noise_m: 0.012
      range_m: [0.5, 50.0]
      dropout: 0.01
    ref_from_sensor: {t_m: [-0.7, -0.35, 0.9], quat_xyzw: [0.596367811, -0.379928197, 0.379928197, 0.596367811]}
    source: {type: sim}
  - name: corner_right
    modality: lidar2d
    frame_rate_hz: 25
    lidar:
      angle_range_deg: [-135.0, 135.0]
      angular_resolution_deg: 0.5
      range_noise_m: 0.012
      range_m: [0.5, 50.0]
      dropout: 0.01
    ref_from_sensor: {t_m: [0.7, -0.35, 0.9], quat_xyzw: [-0.379928197, 0.596367811, -0.596367811, -0.379928197]}
    source: {type: sim}
