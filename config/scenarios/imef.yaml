# Test case 2 of the paper: an IMEF-like spinning rocket (about 6 rev/s) whose coning grows
# after 240 s (SCENARIOS.md).  The date and time are chosen for the sun geometry (not
# historical).  Copy and edit; every key is optional and defaults to the values below
# (MODEL.md section 10).  Override from the command line with
#   rocket-ads simulate imef --set duration_s=60 --set gyro.noise_deg_rt_s=[0.2,0.2,0.2]
name: imef
description: "paper test case 2 (IMEF-like): 6 rev/s spin, spin-down and coning growth after 240 s"
seed: 1
duration_s: 300.0            # from the first sample [s]
initial_roll_deg: null       # null = drawn from the seed
launch:
  utc: "2005-07-10T12:00:00" # launch time (UTC)
  lat_deg: 69.2943           # Andøya
  lon_deg: 16.0200
  alt_m: 0.0
  elevation_deg: 85.0
  azimuth_deg: 0.0           # from north towards east
  apogee_m: 110000.0         # geodetic apogee the ballistic trajectory is shaped to
  clock_offset_s: 0.0        # first sample this long after launch
  min_alt_m: 2000.0          # flight cut when the descent reaches this altitude
rates:
  gyro_hz: 200.0
  tam_hz: null               # null = the gyro rate (shared stamps)
  position_hz: 10.0          # gps/fix
motion:
  type: spin_coning          # torque-free prolate spinner
  ix_over_it: 0.05           # lambda = (1 - Ix/It) wx
  spin:                      # wx, piecewise linear through the knots [rev/s]
    t_s: [0.0, 240.0, 300.0]
    rev_s: [6.0, 6.0, 4.0]
  coning:                    # |transverse rate| a(t): wy = a cos(int lambda), wz = -a sin(..)
    law: exponential         # constant | linear | exponential (log-linear between knots)
    t_s: [0.0, 240.0, 300.0]
    deg_s: [2.0, 2.0, 80.0]
    phase_deg: 0.0
truth:
  substeps: 1                # 1 = q_{k+1} = exp(1/2 Omega(w_k) dT) q_k (the paper)
  field_interp_hz: 10.0      # IGRF grid rate (cubic spline to the TAM stamps); null = every stamp
gyro:
  bias_deg_s: [1.0, 0.5, 0.7]
  misalignment_deg: [0.4, 0.6, -0.6]      # ex, ey, ez
  scale_e3: [17.5, 8.7, 12.2]             # lg, x 1e-3
  noise_deg_rt_s: [1.4, 0.3, 0.3]         # spectral density s_v
  noise_form: sensor         # sensor: noise in the reading (physical); process: in the truth rate
  sampling: instantaneous    # the rate at the stamp; mean: over the interval ending there
tam:
  misalignment_deg: [1.0, 1.3, 1.5, 0.8, 1.0, 1.2]   # rxy, rxz, ryz, ryx, rzx, rzy
  scale_e3: [3.0, 2.5, 3.5]               # lm, x 1e-3
  bias_nT: [100.0, 130.0, 150.0]
  noise_nT: 190.0
field_error:                 # truth-only IGRF model error (ECI axes)
  enabled: true
  bias_nT: [50.0, 50.0, 50.0]
  gm_tau_s: 500.0            # first-order Gauss-Markov correlation time
  gm_std_nT: 0.4             # driving white-noise std per gyro sample
dss:
  misalignment_deg: [0.7, -0.7, 0.5]      # phi_s, theta_s, psi_s
  bias_px: 3.0
  scale_error_px: -28.6
  noise_px: 1.5
  mount_euler_deg: [0.0, 0.0, 0.0]        # T0 (1-2-3 Euler); zero = boresight on body +z
  sun_from_s: 65.0           # nose-cone ejection
  plane_margin_deg: 0.1      # visibility plane tolerance = half a sample's rotation + this
