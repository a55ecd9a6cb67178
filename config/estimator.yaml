# Estimator (MEKF) parameters -- ROS 2 params-file format, read by
#   rocket-ads estimate BAG --params-file config/estimator.yaml
# and by rocket_ads.estimation.mekf.FilterConfig.from_params().
# Units are the estimator's internal ones: rad, rad/s, nT, px (deg values in the comments).
# Vectors follow the state order of MODEL.md section 3 / rocket_ads.estimation.state.
estimator:
  ros__parameters:
    # "full" = the 29-state filter; "six_state" = attitude + gyro bias only (the other 23
    # parameters held at nominal zero) -- the paper's baseline.
    mode: full

    # ---- process noise spectral densities (P-26) --------------------------------------
    # gyro rate white noise per axis [rad/sqrt(s)]: 1.4, 0.3, 0.3 deg/sqrt(s) (MODEL.md 10;
    # CAPER-like flights: 0.2 deg/sqrt(s) on each axis)
    s_v: [0.024434609527920613, 0.005235987755982988, 0.005235987755982988]
    # true: an IMU that declares its per-sample noise variance on the diagonal of
    # imu/data_raw angular_velocity_covariance (REP-145; the simulator does) sets s_v =
    # sqrt(variance * dT) instead of the line above; false: always s_v above.  A zero
    # (unknown) covariance falls back to s_v.  The choice is logged and in summary.json.
    use_imu_covariance: true
    # positions from a CSV file (columns t [UTC epoch s or ISO 8601], lat_deg, lon_deg,
    # alt_m) instead of the gps/fix topic; "" = the topic.  rocket-ads: --trajectory FILE
    trajectory_file: ""
    # gyro before the filter's first step kept in the state record [s]: the smoother carries
    # its start back over it, so attitude.csv has rows from launch (older pad time dropped)
    pre_start_s: 120.0
    # when the position track (gps/fix or the trajectory file) ends before the sensors:
    # continue it this long on the ballistic arc fitted to its last 20 s (only if those are
    # ballistic: fitted acceleration = gravity within 1 m/s^2), so the later TAM readings keep
    # their reference field (logged as a warning; wrong under thrust or drag after the end);
    # when it starts after them (a receiver that acquired late), likewise back in time on the
    # arc of its first 20 s (wrong before burnout; live, the readings before the track wait
    # for those 20 s of fixes)
    # [s]; 0 = readings outside the track are rejected (no_position)
    position_extrapolation_s: 600.0
    # topic path (ros2 run, live telemetry): end the run, complete, once no input arrived for
    # this long after the first message, e.g. when the player is done [s wall]; 0 = run
    # until Ctrl-C (which still processes what was received before closing the record)
    idle_timeout_s: 0.0
    # gyro-bias random walk [rad/s/sqrt(s)] (near zero: a random constant)
    s_u: [1.0e-7, 1.0e-7, 1.0e-7]
    # gyro m_g = [ex, ey, ez, lgx, lgy, lgz] random walk [rad/sqrt(s) x3, 1/sqrt(s) x3]
    s_g: [1.0e-8, 1.0e-8, 1.0e-8, 1.0e-8, 1.0e-8, 1.0e-8]
    # TAM m_m = [rxy, rxz, ryz, lmx, lmy, lmz, ryx, rzx, rzy] random walk
    # [rad/sqrt(s) x3, 1/sqrt(s) x3, rad/sqrt(s) x3]
    # ryz, rzy [rad/sqrt(s)] and lmy, lmz [1/sqrt(s)]: 3e-4 (was 1e-8), the others 1e-8.
    # Reason: in body axes the transverse part of the (unmodelled) ECI reference-field error
    # spins in step with the transverse field, so it is a TAM roll ((ryz - rzy)/2) plus a
    # common transverse scale ((lmy + lmz)/2) -- constant calibration states -- except that it
    # drifts (Gauss-Markov, ~100 nT per 300 s over |B_t| ~ 14000 nT on imef: ~3e-4 per 100 s).
    # With near-zero walk the drift went into the attitude about the field (seen by the DSS
    # only): imef seed 7 filter 1.75 -> 1.14 deg, smoother 0.80 -> 0.48 deg; imef seeds 1-9 worst
    # filter 1.75 -> 1.39 deg, worst smoother 0.80 -> 0.68 deg.  1e-4 is too slow (seed 7 1.63
    # deg); 1e-3 costs imef seed 3 (1.47 deg); walking all nine states (3e-4) or more costs
    # caper (slow spin, 1000 s: smoother worst 0.33 -> 0.38 deg).  Cost: caper seed 6 smoother
    # 0.332 -> 0.341 deg; the matched-model (no field error) imef seed 9 smoother 3-sigma
    # containment 0.99 -> 0.94 (seed 2 0.946 -> 0.972).
    s_m: [1.0e-8, 1.0e-8, 3.0e-4, 1.0e-8, 3.0e-4, 3.0e-4, 1.0e-8, 1.0e-8, 3.0e-4]
    # TAM-bias random walk [nT/sqrt(s)]: absorbs the reference-field model error (IGRF
    # bias and drift, not in the filter's model), MODEL.md section 11
    s_b: [5.0, 5.0, 5.0]
    # DSS m_s = [phi_s, theta_s, psi_s, bs, de] random walk [rad/sqrt(s) x3, px/sqrt(s) x2]
    s_s: [1.0e-8, 1.0e-8, 1.0e-8, 1.0e-5, 1.0e-4]

    # ---- measurement noise (P-35) -----------------------------------------------------
    # TAM white noise 1-sigma per axis [nT]: the sensor's 190 nT inflated to 300 nT to cover the
    # reference-field error (in body axes its transverse part spins with the rocket, so the
    # TAM-bias walk cannot absorb it), MODEL.md section 11; measured better on all three
    # standard scenarios (IMEF mean error 1.52 -> 1.05 deg)
    s_tam: 300.0
    s_dss: 1.5            # DSS centroid white noise 1-sigma [px]
    # sun-plane pseudo-measurement (rocket_ads/sensors/sun_sensor.py plane_predict): a reading
    # is stamped at the gyro sample nearest the sun's crossing of the sensor plane, so at the
    # stamp the sun is in the plane to within half a sample's rotation (uniform); one scalar
    # update s_y = 0 per reading.  Not in the paper's model: the centroid sees the spin phase
    # only to second order.  Window in gyro intervals (1 = nearest sample); 0 = off.
    # Shipped flights, seeds 1-9, mean filter/smoother error: imef 1.066/0.535 -> 0.972/0.518,
    # rich 0.756/0.506 -> 0.733/0.490, caper 0.445/0.287 -> 0.435/0.287 deg; matched-model
    # imef Monte Carlo NEES (25 runs) filter 36.0 -> 29.9.
    dss_plane_window: 1.0
    dss_plane_floor_deg: 0.05  # 1-sigma added to it [deg] (modelling margin)
    # held-reading gyro noise (FilterConfig.held_noise): a reading held over a longer interval
    # than the nominal (lost telemetry frames) carries its one sample of noise over all of it,
    # so Q's gyro block grows as the interval squared; identical on regular data.  IMEF with 5 %
    # of its readings lost in 50 ms bursts: smoother 1.42 deg (74 % in 3-sigma) with false,
    # 0.55 deg (98 %) with true.  false = MODEL.md section 4 literally.
    held_noise: true
    # gyro holes (FilterConfig.gyro_bridge_s, rocket_ads/sensors/gyro.py bridge_rates): over an
    # interval longer than 1.5 nominal ones (lost frames) and at most this long, hold the rate
    # of the rotation a least-squares cubic through the 4 readings on each side gives, not the
    # last reading (which misses the rate's change: degrees per hole on a coning or rolling
    # rocket).  5 % of the readings lost in 10-sample bursts (benchmarks/frame_losses.py,
    # smoother mean error): CAPER 2.84 -> 0.27 deg, RICH 128 -> 0.59 deg, IMEF 0.64 -> 0.48 deg
    # (CAPER 10 %: 47 -> 0.29 deg; with a 1 s limit one 1.05 s hole stayed unbridged and lost
    # that flight, hence 2 s).  A hole over about 39 lost readings (where the fit's noise
    # would be 6 times a held reading's) holds the reading.  Regular data has no hole: identical.
    # The live path waits for 5 more readings before it takes one as final (25 ms at 200 Hz,
    # 250 ms at 20 Hz).  [s]; 0 = hold the reading.
    gyro_bridge_s: 2.0
    # lost gyro holes (FilterConfig.reacquire_deg, rocket_ads/sensors/gyro.py lost_holes): a
    # hole over which the attitude becomes more uncertain than this on some axis -- held over:
    # by the rate's change measured before it (its structure function; RICH's 1000 deg/s roll
    # oscillation over 0.2-0.8 s of lost 50 ms frames); bridged: by the bridge's error on
    # trial holes -- is lost: the filter re-acquires the attitude at the hole's end from the
    # first sun reading after it (the initializer with the filter's calibration, turned back
    # with the gyro), keeps its calibration, and the smoother does not carry the attitude
    # across the hole.  RICH with 5 % of its 50 ms frames lost in runs: smoother 131 deg (lost
    # for the rest of the flight) -> 1.4 deg.  The steps after such a hole wait for that sun
    # reading (at most 10 s; none by then: no updates, the attitude unknown, until one comes).
    # [deg]; 0 = never.
    reacquire_deg: 30.0

    # ---- initial 1-sigma (diagonal P0; the calibration starts at cal0) --------------------
    sig0_da_field: 0.17453292519943295   # attitude about the measured field [rad] (10 deg)
    sig0_da: 0.05235987755982989         # attitude across the field [rad] (3 deg)
    # gyro bias [rad/s] (1.5 deg/s)
    sig0_beta: [0.026179938779914945, 0.026179938779914945, 0.026179938779914945]
    # m_g: [rad x3 (1 deg), 1 x3]
    sig0_mg: [0.017453292519943295, 0.017453292519943295, 0.017453292519943295, 0.02, 0.02, 0.02]
    # m_m: [rad x3 (2 deg), 1 x3, rad x3 (2 deg)]
    sig0_mm: [0.03490658503988659, 0.03490658503988659, 0.03490658503988659, 0.005, 0.005, 0.005,
              0.03490658503988659, 0.03490658503988659, 0.03490658503988659]
    sig0_b: [300.0, 300.0, 300.0]        # TAM bias [nT]
    # m_s: [rad x3 (1 deg), px, px]
    sig0_ms: [0.017453292519943295, 0.017453292519943295, 0.017453292519943295, 5.0, 40.0]
    # initial calibration estimate (26 values in state order, internal units); nominal zero
    cal0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
           0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    # ---- sun sensor geometry ----------------------------------------------------------------
    # nominal mounting T0 (sensor <- body) as 1-2-3 Euler angles [deg]; zero = boresight on
    # body +z (the paper).  T0 = Rotation.from_euler("xyz", angles, degrees=True).as_matrix().T
    T0_euler_deg: [0.0, 0.0, 0.0]
    e0: 571.4285714285714  # pinhole height in pixels, h / pitch = 4 mm / 7 um [px]

    # ---- gating (0 = off) ----------------------------------------------------------------
    # A reading whose NIS exceeds the gate is not used (counted as rejected "nis_gate"): a
    # sun glint or a corrupted TAM reading that passes the checks below.  100 = 10 sigma for
    # the DSS; the node's defaults (FilterConfig itself has them off).
    tam_gate: 100.0        # reject a TAM reading with NIS (3 dof) above this [1]
    dss_gate: 100.0        # reject a DSS reading with NIS (1 dof) above this [1]

    # ---- input validation (rocket_ads.estimation.validation; not FilterConfig fields) -----
    # Each rejected sample is logged (topic, stamp in ns and UTC, reason) and counted per
    # topic and reason on diagnostics and in the record / summary.json ("rejected").
    gyro_range: 69.81317007977318   # a gyro component at or beyond this is "saturated"
                                    # [rad/s] (4000 deg/s); 0 = off
    gyro_spike: 10.0       # a gyro component changing more than this between consecutive
                           # samples is a "spike" [rad/s] (573 deg/s); 0 = off
    spike_reset: 3         # after this many consecutive spikes the new level is accepted [1]
    gap_s: 0.1             # a gyro interval above this is a flagged gap (propagated) [s]
    max_gap_s: 1.0         # a gyro gap above this stops the run (exit 1); a forward stamp jump
                           # above it must be confirmed by the next sample ("stamp_jump") [s]
    stamp_hold: 1.5        # so must a forward stamp step above this many nominal intervals of
                           # the topic (median of its last 9): a wrong future stamp (a flipped
                           # nanosec bit: up to 0.54 s) is rejected, not the readings after
                           # it as out of order [1]; 0 = only steps above max_gap_s
    field_tolerance_nT: 6000.0  # scalar check: | |B~| - |B_igrf| | above this is rejected
                                # ("field_magnitude") [nT]; 0 = off
    sun_max_px: 1024.0     # a centroid beyond +-this is "off_array" [px]; 0 = off

    # ---- start and re-initialisation (MODEL.md section 8, paper section V) -----------------
    reinit_check_s: 20.0   # watch the NIS this long after a start [s]; 0 = never re-initialise
    reinit_window: 20      # sun readings per NIS window [1]
    reinit_alpha: 0.001    # false-alarm probability per window of the chi-square test [1]
    reinit_threshold: 0.0  # explicit windowed-mean NIS threshold [1]; 0 = chi2 bound (6.24)
    max_reinit: 5          # at most this many re-initialisations [1]
    init_margin_deg: 3.0   # initializer's plane-tolerance margin [deg]
    init_grid_deg: 0.01    # initializer's phi grid [deg]
    # postflight two-pass start (rocket_ads/estimation/pilot.py): a pilot filter + smoother
    # over this many seconds after the first sun reading gives the start attitude (the
    # initializer's is 1-19 deg off on IMEF-like flights, and the first tens of seconds at
    # such errors leave linearisation errors in the calibration).  Used by rocket-ads
    # estimate/process and the input_bag path; the live (topic) node ignores it.  0 = off.
    # Matched-model IMEF Monte Carlo (12 runs): NEES filter/smoother 49.9/50.3 -> 26.8/31.4
    # (29 expected), mean error 1.22/0.58 -> 0.98/0.46 deg; shipped flights neutral.
    pilot_window_s: 60.0
    # postflight relinearised pass (FilterConfig.relinearise): a first pass (filter + smoother
    # over the whole flight, from the same start) gives the calibration at which the TAM, DSS
    # and sun-plane rows are evaluated; predictions, attitude and propagation stay at the
    # running estimate.  Rows at the running calibration take it while it is still far off
    # early in the flight and those linearisation errors stay in the estimate.  Matched-model
    # Monte Carlo (25 runs): IMEF NEES filter/smoother 31.8/36.7 -> 27.5/33.3, with the
    # calibration drawn from the prior 64.8/65.9 -> 38.4/37.6 (CAPER drawn: filter 89 -> 94 %
    # of the steps inside), IMEF filter error 0.85 -> 0.75 deg; shipped flights neutral
    # (CAPER seeds 1-29 smoother 0.2869 -> 0.2864 deg); make demo filter 1.095 -> 1.003 deg.
    # Costs one more filter + smoother pass (make demo 13.5 s).  Same use as pilot_window_s;
    # false = off.
    relinearise: true

    # ---- what a gyro reading stands for (FilterConfig.gyro_sample) --------------------------
    # hold: the reading's rate is held from its stamp to the next sample (the paper's P-37;
    # the standard simulated flights propagate their truth that way).  instantaneous: the
    # reading is the body rate at its stamp (a real rocket's sampled continuous rate).  mean:
    # the mean rate over the interval that ends at its stamp (a delta-angle IMU).  The last
    # two hold each interval's two-sample rate (sensors/gyro.py interval_rates).  The wrong
    # choice is invisible in the innovations (the TAM/DSS misalignment states absorb the roll
    # lag of half or a whole sample; imef/caper TAM NIS 1.25 whichever) and costs degrees.
    # Smoother mean error [deg], seeds 1-3, gyro_sample hold / instantaneous / mean
    # (benchmarks/gyro_sample.py; "fine" = truth in 50 sub-steps, i.e. continuous motion):
    #   truth                imef               caper              rich
    #   held (standard)      0.46 / 2.98 / 5.8  0.28 / 6.08 / 12   0.46 / 1.90 / 10
    #   fine, rate at stamp  2.76 / 0.46 / 3.1  5.99 / 0.28 / 6.2  2.33 / 0.46 / 2.1
    #   fine, interval mean  5.65 / 2.83 / 0.45 12.1 / 6.10 / 0.28 66.0 / 2.41 / 0.46
    # Know your IMU's stamps.
    gyro_sample: hold
    gyro_sample_max_dt_s: 0.25  # instantaneous/mean: a longer interval is a gap (holds) [s]

    # ---- gyro regressor (see FilterConfig.gyro_regressor) -----------------------------------
    # rate entering Gamma_g(.) in w_hat and in F: raw (MODEL.md 2.1), previous, neighbors.
    # smoothed: the relinearised pass's regressor from the first pass's smoothed attitude,
    # blended with the raw reading by its reliability (rocket_ads/estimation/pilot.py,
    # benchmarks/gyro_regressor.py): removes the gyro's errors in variables (MODEL.md 11)
    # where the noise exceeds the transverse motion (IMEF filter mean error 1.07 -> 0.81 deg,
    # physical-gyro Monte Carlo filter NEES 341 -> 56) but leaves the smoother as it is.
    # Postflight with relinearise (the first pass supplies it; the state record stores it on
    # ads/record/gyro_regressor); the live node, without a first pass, uses raw.  Off because
    # it models white noise in the gyro's output; for rate noise in the body's motion (the
    # matched-model Monte Carlo's gyro.noise_form: process) raw is exact and smoothed makes
    # IMEF's NEES 31 -> 355.
    gyro_regressor: raw
