rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    rocket_ads.digest: '{"/imu/data_raw": {"count": 20801, "sum": "5611c2fb29344627a0ce0ff648d0e109f69b1df1a372e77f1c53e8d91f4bc89f"},
      "/imu/mag": {"count": 20801, "sum": "f417f2d2915056b64634597c574b6f4f86d5b5860205970614e675e3b0e0dbf3"},
      "/sun_sensor/centroid": {"count": 738, "sum": "90aed6338a9dfecf52ce247efbcad6f3f94f0689ee879f702f05fe5f7e4624fc"},
      "/gps/fix": {"count": 10401, "sum": "b5bf06c3605d725570063d121e751cd3830df52063afbc6238dffca2c109427b"},
      "/truth/attitude": {"count": 20801, "sum": "399cc8b3f35d07b6f4942927c6c39d5e5d8af7fd6e8ebbdde42503e26b795b7d"},
      "/truth/rate": {"count": 20801, "sum": "e83e2410519e4c5c5d015d6a301ca8a907661187c94b1ec1a2766433c3da3306"},
      "/truth/calibration": {"count": 1, "sum": "fa4bf9b45bf59b7d34e6bb0eb7e97a35ef8f21dff11657beb3f18e819327dbd5"}}'
    rocket_ads.meta: '{"scenario": "caper", "seed": 1, "scenario_dict": {"name": "caper",
      "description": "paper test case 3 (CAPER-like): slow spin-down, linear coning
      growth, 1360 km apogee", "seed": 1, "duration_s": 1040.0, "initial_roll_deg":
      null, "launch": {"utc": "1999-01-21T06:13:30", "lat_deg": 69.2943, "lon_deg":
      16.02, "alt_m": 0.0, "elevation_deg": 85.0, "azimuth_deg": 0.0, "apogee_m":
      1360000.0, "clock_offset_s": 181.0, "min_alt_m": 2000.0}, "rates": {"gyro_hz":
      20.0, "tam_hz": null, "position_hz": 10.0}, "motion": {"type": "spin_coning",
      "ix_over_it": 0.05, "rich": {"amplitude_deg_s": [1000.0, 500.0, 500.0], "frequency_hz":
      [4.0, 0.1, 0.15], "phase_deg": [0.0, 0.0, 0.0]}, "spin": {"t_s": [0.0, 1040.0],
      "rev_s": [1.0, 0.5]}, "coning": {"law": "linear", "t_s": [0.0, 1040.0], "deg_s":
      [2.0, 30.0], "phase_deg": 0.0}}, "truth": {"substeps": 1, "field_interp_hz":
      10.0}, "gyro": {"bias_deg_s": [1.0, 0.5, 0.7], "misalignment_deg": [0.4, 0.6,
      -0.6], "scale_e3": [17.5, 8.7, 12.2], "noise_deg_rt_s": [0.2, 0.2, 0.2], "noise_form":
      "sensor"}, "tam": {"misalignment_deg": [1.0, 1.3, 1.5, 0.8, 1.0, 1.2], "scale_e3":
      [3.0, 2.5, 3.5], "bias_nT": [100.0, 130.0, 150.0], "noise_nT": 190.0}, "field_error":
      {"enabled": true, "bias_nT": [50.0, 50.0, 50.0], "gm_tau_s": 500.0, "gm_std_nT":
      0.4}, "dss": {"misalignment_deg": [0.7, -0.7, 0.5], "bias_px": 3.0, "scale_error_px":
      -28.6, "noise_px": 1.5, "mount_euler_deg": [0.0, 0.0, 0.0], "sun_from_s": 0.0,
      "plane_margin_deg": 0.1}, "source": "/work/main/config/scenarios/caper.yaml"},
      "counts": {"gyro": 20801, "mag": 20801, "sun": 738, "pos": 10401}, "launch_ns":
      916899210000000000, "first_stamp_ns": 916899391000000000, "duration_s": 1040.0,
      "truncated": false, "initial_roll_deg": 251.65243707726083, "rail_speed_mps":
      4710.740369645683, "apogee_m": 1360000.0000000363, "apogee_s_after_launch":
      619.245766938671, "first_sun_s": 1.0, "first_sun_t_ns": 916899392000000000,
      "random_streams": {"roll": 0, "gyro": 1, "tam": 2, "field": 3, "dss": 4}, "simulator_elapsed_s":
      0.5073682729999973}'
  duration:
    nanoseconds: 1040000000000
  files:
  - duration:
      nanoseconds: 1040000000000
    message_count: 94344
    path: caper.mcap
    starting_time:
      nanoseconds_since_epoch: 916899391000000000
  message_count: 94344
  relative_file_paths:
  - caper.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 916899391000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 20801
    topic_metadata:
      name: /imu/data_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 20801
    topic_metadata:
      name: /imu/mag
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/MagneticField
      type_description_hash: 
        RIHS01_e80f32f56a20486c9923008fc1a1db07bbb273cbbf6a5b3bfa00835ee00e4dff
  - message_count: 738
    topic_metadata:
      name: /sun_sensor/centroid
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PointStamped
      type_description_hash: 
        RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
  - message_count: 10401
    topic_metadata:
      name: /gps/fix
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/NavSatFix
      type_description_hash: 
        RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404
  - message_count: 20801
    topic_metadata:
      name: /truth/attitude
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/QuaternionStamped
      type_description_hash: 
        RIHS01_381add86c6c3160644d228ca342182c7fd6c7fab11c7a85ad817a9cc22dbac6e
  - message_count: 20801
    topic_metadata:
      name: /truth/rate
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/Vector3Stamped
      type_description_hash: 
        RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
  - message_count: 1
    topic_metadata:
      name: /truth/calibration
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  version: 9
