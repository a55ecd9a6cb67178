# One step of the estimator's forward pass (MODEL.md sections 6-7): everything the RTS
# smoother needs at this step.  Written by the estimator into its state record bag on the
# topic ads/record/step; read by the smoother.  Internal units: rad, rad/s, nT, px.
#
# The transition Phi_k and process noise Q_k from this step to the next are NOT stored: they
# are a deterministic function of (w_hat, gyro, dt to the next step's stamp, the record's
# process-noise densities qc) and are rebuilt bit-identically with
# rocket_ads.estimation.discretization.discretize (the filter's own function).  With
# gyro_regressor "smoothed" the rate in Gamma_g is not the raw gyro: the record then has it
# per step on ads/record/gyro_regressor (geometry_msgs/Vector3Stamped, the step's stamp).
#
# Coordinates: the filter's.  In cal_*, dx_plus and p_plus the TAM-bias slots (b_x b_y b_z)
# hold the bias in the sensor's output axes, c = Sm b (rocket_ads.estimation.coordinates,
# to_model converts to MODEL.md's b); the record's open meta says so with
# "tam_bias_coordinates": "output" (a record without that key holds b).
std_msgs/Header header      # stamp = the step's time (UTC); frame_id = "body"
uint32 step                 # step index, 0 = the accepted start
bool is_gyro                # a gyro sample has this stamp
uint32 gyro_index           # index of the held gyro sample in the input bag's imu topic
float64[4] q_minus          # a-priori attitude, body in ECI, (x, y, z, w) = paper (q1..q4)
float64[26] cal_minus       # a-priori calibration, state order (see Calibration.msg names)
float64[4] q_plus           # a-posteriori attitude
float64[26] cal_plus        # a-posteriori calibration
float64[29] dx_plus         # the update K nu made at this step (zeros where none)
float64[435] p_plus         # a-posteriori covariance P+ (29x29), upper triangle, row-major
float64[3] w_hat            # calibrated body rate after the update [rad/s]
float64[3] gyro             # raw gyro rate held at this step [rad/s]
float64 nis                 # total NIS of this step's updates (NaN where none)
float64[87] sens_plus       # a-posteriori sensitivity D+ (29x3, row-major) of the error state to a
                            # constant ECI offset of the reference field [per nT] (the consider
                            # term P + sigma_c^2 D D^T; mekf.FilterResult.sens_plus). Records
                            # written before it have no such field: read as NaN (no term).
uint8 dof                   # rows in this step's updates (0 where none)
