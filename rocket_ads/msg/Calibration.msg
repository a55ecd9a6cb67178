# The 26 calibration parameters of the rocket_ads estimator with their 1-sigma uncertainties.
#
# Published on ads/calibration (INTERFACES.md): the forward filter's history (source "filter",
# header.stamp = UTC time of the estimate) and the smoother's final values (source "smoother").
# names/units follow truth/calibration, in state order:
#   beta_x beta_y beta_z (rad/s), eps_x eps_y eps_z (rad), lg_x lg_y lg_z (1),
#   rho_xy rho_xz rho_yz (rad), lm_x lm_y lm_z (1), rho_yx rho_zx rho_zy (rad),
#   b_x b_y b_z (nT), phi_s theta_s psi_s (rad), b_s de (px)
std_msgs/Header header
string[] names
float64[] values
float64[] sigmas
string[] units
string source
