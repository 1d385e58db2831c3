# Retrace recording, format v1 (docs/recording-format.md)
format_version: 1
name: "tiny"
created_by: "driver tests"
cameras:
  - name: "left"
    width: 32
    height: 24
    fx: 20
    fy: 20
    cx: 15.5
    cy: 11.5
    distortion_model: "radtan"
    distortion: [0.01, -0.002, 0, 0, 0]
    T_vehicle_cam:
      translation: [1.5, 0.15, 2]
      quaternion_xyzw: [0.5, -0.5, 0.5, -0.5]
  - name: "right"
    width: 32
    height: 24
    fx: 20
    fy: 20
    cx: 15.5
    cy: 11.5
    distortion_model: "radtan"
    distortion: [0.01, -0.002, 0, 0, 0]
    T_vehicle_cam:
      translation: [1.5, -0.15, 2]
      quaternion_xyzw: [0.5, -0.5, 0.5, -0.5]
stereo:
  - left: "left"
    right: "right"
    baseline_m: 0.3
can:
  signals:
    - role: "wheel_speed"
      kind: "j1939_ccvs"
      source_address: 0
      interface: "can0"
    - role: "yaw_rate"
      kind: "j1939_vdc2"
      source_address: 11
      interface: "can0"
groundtruth:
  frame: "left"
