# The set-up of Santos et al. 2020, Figure 1 (ATLASCAR1, adapted from Pereira et al. 2016):
# three LiDARs and one camera, each producing its own cloud of ball centres. Here the
# camera is the reference; a 64-beam LiDAR sits on the roof above it and two smaller
# LiDARs (32 and 16 beams) at the front corners, turned 25 deg towards the middle.
# Frames: the camera's is an OpenCV optical frame (x right, y down, z forward); a
# LiDAR's is the ROS one (x forward, y left, z up), so a level LiDAR looking where the
# camera looks has ref_from_sensor quat_xyzw [0.5, -0.5, 0.5, 0.5] (x_lidar = z_cam,
# y_lidar = -x_cam, z_lidar = -y_cam). Metres, degrees by name.
name: figure1
reference: cam
ball: {radius_m: 0.25, colour_hint_rgb: [255, 110, 0]}
sensors:
  - name: cam
    modality: rgb
    resolution: [1280, 720]
    camera_matrix: [[900.0, 0.0, 639.5], [0.0, 900.0, 359.5], [0.0, 0.0, 1.0]]
    distortion_model: plumb_bob
    distortion_coefficients: [-0.05, 0.02, 0.0, 0.0, 0.0]
    frame_rate_hz: 30
    working_range_m: [1.5, 6.0]
    ref_from_sensor: {t_m: [0.0, 0.0, 0.0], rpy_deg: [0.0, 0.0, 0.0]}
    source: {type: sim}
  - name: roof            # 64 beams, 45 deg vertical FOV, 1024 columns (an OS1-64 in 1024x10 mode)
    modality: lidar3d
    frame_rate_hz: 10
    lidar:
      beams: 64
      vertical_fov_deg: [-22.5, 22.5]
      columns: 1024
      range_noise_m: 0.02
      range_m: [0.5, 100.0]
      dropout: 0.02
    ref_from_sensor: {t_m: [0.1, -0.6, -0.4], quat_xyzw: [0.5, -0.5, 0.5, 0.5]}
    source: {type: sim}
  - name: left            # 32 beams, 1 deg apart (a VLP-32-like sensor), front left corner
    modality: lidar3d
    frame_rate_hz: 10
    lidar:
      beams: 32
      vertical_fov_deg: [-16.0, 15.0]
      columns: 1024
      range_noise_m: 0.02
      range_m: [0.5, 100.0]
      dropout: 0.02
    ref_from_sensor: {t_m: [-0.8, 0.5, 0.3], quat_xyzw: [0.596367811, -0.379928197, 0.379928197, 0.596367811]}
    source: {type: sim}
  - name: right           # 16 beams, 2 deg apart (a VLP-16-like sensor), front right corner
    modality: lidar3d
    frame_rate_hz: 10
    lidar:
      beams: 16
      vertical_fov_deg: [-15.0, 15.0]
      columns: 1024
      range_noise_m: 0.02
      range_m: [0.5, 100.0]
      dropout: 0.02
    ref_from_sensor: {t_m: [0.8, 0.5, 0.3], quat_xyzw: [-0.379928197, 0.596367811, -0.596367811, -0.379928197]}
    source: {type: sim}
