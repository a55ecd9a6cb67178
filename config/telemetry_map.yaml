# Column map for `rocket-ads import TELEMETRY.csv --map MAP.yaml --out BAG`
# (rocket_ads.telemetry).  This one reads config/examples/telemetry_example.csv.
#
# time.base: utc  -> the time column is UTC: seconds since the Unix epoch (decimal, parsed
#                    exactly) or ISO 8601 strings ("2005-07-10T12:01:05.125Z")
#            met  -> mission-elapsed time since time.launch_utc
# time.unit: s | ms | us | ns (numeric time values)
# units: imu deg/s | rad/s;  mag nT | uT | gauss | G | T;  sun px;
#        gps [deg|rad, deg|rad, m|km] for latitude, longitude (WGS-84 geodetic), altitude
#        (ellipsoidal)
# A topic takes the rows where all its columns are filled; a topic may read another time
# column with `time_column: NAME`.  frames: header.frame_id of each topic (optional).
time:
  column: met_s
  base: met
  unit: s
  launch_utc: "1999-01-21T06:13:30"
topics:
  imu:
    columns: [gx_dps, gy_dps, gz_dps]
    unit: deg/s
  mag:
    columns: [bx_G, by_G, bz_G]
    unit: gauss
  sun:
    column: sun_px
    unit: px
  gps:
    columns: [lat_deg, lon_deg, alt_m]
    units: [deg, deg, m]
frames:
  imu: imu
  mag: tam
  sun: sun_sensor
  gps: gps
