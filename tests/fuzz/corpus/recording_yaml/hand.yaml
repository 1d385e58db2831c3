format_version: 1
name: hand
cameras:
  - name: left
    width: 32
    height: 24
    fx: 20
    fy: 20.0
    cx: 15.5
    cy: 11.5
    T_vehicle_cam: {translation: [0, 0.15, 0], quaternion_xyzw: [0, 0, 0, 1]}
  - name: right
    width: 32
    height: 24
    fx: 20
    fy: 20
    cx: 15.5
    cy: 11.5
    distortion: [0, 0, 0, 0, 0]
    T_vehicle_cam:
      translation: [0, -0.15, 0]
      quaternion_xyzw: [0, 0, 0, 2]
stereo:
  - {left: left, right: right, baseline_m: 0.3}
can:
  signals:
    - {role: wheel_speed, kind: j1939_ccvs, source_address: 0}
