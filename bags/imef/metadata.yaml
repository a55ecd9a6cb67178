rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    rocket_ads.digest: '{"/imu/data_raw": {"count": 60001, "sum": "16e5baae2122b3a72135c86e445f74e064c44f9374b7ecb050e7a9c9ead2835d"},
      "/imu/mag": {"count": 60001, "sum": "d8d28f765599d740e3d75a4297045306452013dfb923488b336093bd8851f25b"},
      "/sun_sensor/centroid": {"count": 1340, "sum": "bff1cd8bbdc9a8da687fd6b0626c86e87b211f786f110d595acf3288fb17d690"},
      "/gps/fix": {"count": 3001, "sum": "cb72a99edc2106c4ad116526dc51fe80295167e5aba34881721565b1cfd8df02"},
      "/truth/attitude": {"count": 60001, "sum": "547910b652b004e1a8019623309b1d05289691b5cee6b80dc9141dc93fd576f0"},
      "/truth/rate": {"count": 60001, "sum": "8767dbb8cb8d3097f7abb46b6a5cb71508d318a4b854017c97b822d9adeb51ad"},
      "/truth/calibration": {"count": 1, "sum": "b6e16a3e57d1c3a40060fb7f47116c6bed29005cae01e828039e21bad6a4742f"}}'
    rocket_ads.meta: '{"scenario": "imef", "seed": 1, "scenario_dict": {"name": "imef",
      "description": "paper test case 2 (IMEF-like): 6 rev/s spin, spin-down and coning
      growth after 240 s", "seed": 1, "duration_s": 300.0, "initial_roll_deg": null,
      "launch": {"utc": "2005-07-10T12:00:00", "lat_deg": 69.2943, "lon_deg": 16.02,
      "alt_m": 0.0, "elevation_deg": 85.0, "azimuth_deg": 0.0, "apogee_m": 110000.0,
      "clock_offset_s": 0.0, "min_alt_m": 2000.0}, "rates": {"gyro_hz": 200.0, "tam_hz":
      null, "position_hz": 10.0}, "motion": {"type": "spin_coning", "ix_over_it":
      0.05, "rich": {"amplitude_deg_s": [1000.0, 500.0, 500.0], "frequency_hz": [4.0,
      0.1, 0.15], "phase_deg": [0.0, 0.0, 0.0]}, "spin": {"t_s": [0.0, 240.0, 300.0],
      "rev_s": [6.0, 6.0, 4.0]}, "coning": {"law": "exponential", "t_s": [0.0, 240.0,
      300.0], "deg_s": [2.0, 2.0, 80.0], "phase_deg": 0.0}}, "truth": {"substeps":
      1, "field_interp_hz": 10.0}, "gyro": {"bias_deg_s": [1.0, 0.5, 0.7], "misalignment_deg":
      [0.4, 0.6, -0.6], "scale_e3": [17.5, 8.7, 12.2], "noise_deg_rt_s": [1.4, 0.3,
      0.3], "noise_form": "sensor"}, "tam": {"misalignment_deg": [1.0, 1.3, 1.5, 0.8,
      1.0, 1.2], "scale_e3": [3.0, 2.5, 3.5], "bias_nT": [100.0, 130.0, 150.0], "noise_nT":
      190.0}, "field_error": {"enabled": true, "bias_nT": [50.0, 50.0, 50.0], "gm_tau_s":
      500.0, "gm_std_nT": 0.4}, "dss": {"misalignment_deg": [0.7, -0.7, 0.5], "bias_px":
      3.0, "scale_error_px": -28.6, "noise_px": 1.5, "mount_euler_deg": [0.0, 0.0,
      0.0], "sun_from_s": 65.0, "plane_margin_deg": 0.1}, "source": "/work/main/config/scenarios/imef.yaml"},
      "counts": {"gyro": 60001, "mag": 60001, "sun": 1340, "pos": 3001}, "launch_ns":
      1120996800000000000, "first_stamp_ns": 1120996800000000000, "duration_s": 300.0,
      "truncated": false, "initial_roll_deg": 251.65243707726083, "rail_speed_mps":
      1465.0203705833178, "apogee_m": 109999.99969289359, "apogee_s_after_launch":
      151.60802401464616, "first_sun_s": 65.125, "first_sun_t_ns": 1120996865125000000,
      "random_streams": {"roll": 0, "gyro": 1, "tam": 2, "field": 3, "dss": 4}, "simulator_elapsed_s":
      0.4725451479999947}'
  duration:
    nanoseconds: 300000000000
  files:
  - duration:
      nanoseconds: 300000000000
    message_count: 244346
    path: imef.mcap
    starting_time:
      nanoseconds_since_epoch: 1120996800000000000
  message_count: 244346
  relative_file_paths:
  - imef.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1120996800000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 60001
    topic_metadata:
      name: /imu/data_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 60001
    topic_metadata:
      name: /imu/mag
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/MagneticField
      type_description_hash: 
        RIHS01_e80f32f56a20486c9923008fc1a1db07bbb273cbbf6a5b3bfa00835ee00e4dff
  - message_count: 1340
    topic_metadata:
      name: /sun_sensor/centroid
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PointStamped
      type_description_hash: 
        RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
  - message_count: 3001
    topic_metadata:
      name: /gps/fix
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/NavSatFix
      type_description_hash: 
        RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404
  - message_count: 60001
    topic_metadata:
      name: /truth/attitude
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/QuaternionStamped
      type_description_hash: 
        RIHS01_381add86c6c3160644d228ca342182c7fd6c7fab11c7a85ad817a9cc22dbac6e
  - message_count: 60001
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
