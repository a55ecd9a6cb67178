"""The 29-element error state of the MEKF (MODEL.md section 3) and its 26 calibration names.

    x = [ da(3), beta(3), m_g(6), m_m(9), b(3), m_s(5) ]

``da`` is the attitude error (body axes, rad).  The 26 calibration parameters follow in the
order and with the names of INTERFACES.md (``truth/calibration``):

    beta_x beta_y beta_z            gyro bias                          rad/s
    eps_x eps_y eps_z lg_x lg_y lg_z gyro m_g = [ex, ey, ez, lgx, lgy, lgz]   rad, 1
    rho_xy rho_xz rho_yz lm_x lm_y lm_z rho_yx rho_zx rho_zy
                                    TAM m_m                            rad, 1
    b_x b_y b_z                     TAM bias                           nT
    phi_s theta_s psi_s b_s de      DSS m_s                            rad, px
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

N_STATE = 29
N_CAL = 26

DA = slice(0, 3)
BETA = slice(3, 6)
MG = slice(6, 12)
MM = slice(12, 21)
B = slice(21, 24)
MS = slice(24, 29)

# Slices into the 26-element calibration vector (state index minus 3).
CAL_BETA = slice(0, 3)
CAL_MG = slice(3, 9)
CAL_MM = slice(9, 18)
CAL_B = slice(18, 21)
CAL_MS = slice(21, 26)

CAL_NAMES: tuple[str, ...] = (
    "beta_x", "beta_y", "beta_z",
    "eps_x", "eps_y", "eps_z", "lg_x", "lg_y", "lg_z",
    "rho_xy", "rho_xz", "rho_yz", "lm_x", "lm_y", "lm_z", "rho_yx", "rho_zx", "rho_zy",
    "b_x", "b_y", "b_z",
    "phi_s", "theta_s", "psi_s", "b_s", "de",
)  # fmt: skip

CAL_UNITS: tuple[str, ...] = (
    ("rad/s",) * 3 + ("rad",) * 3 + ("1",) * 3 + ("rad",) * 3 + ("1",) * 3 + ("rad",) * 3
    + ("nT",) * 3 + ("rad",) * 3 + ("px",) * 2
)  # fmt: skip

STATE_NAMES: tuple[str, ...] = ("da_x", "da_y", "da_z") + CAL_NAMES
STATE_UNITS: tuple[str, ...] = ("rad",) * 3 + CAL_UNITS

_DEG = np.pi / 180.0


def paper_truth_calibration() -> NDArray[np.float64]:
    """The truth-model calibration of MODEL.md section 10, in state order and internal units."""
    cal = np.empty(N_CAL)
    cal[CAL_BETA] = np.array([1.0, 0.5, 0.7]) * _DEG
    cal[CAL_MG] = np.concatenate([np.array([0.4, 0.6, -0.6]) * _DEG, [17.5e-3, 8.7e-3, 12.2e-3]])
    # m_m = [rxy, rxz, ryz, lmx, lmy, lmz, ryx, rzx, rzy]
    cal[CAL_MM] = np.array([1.0, 1.3, 1.5, 0.0, 0.0, 0.0, 0.8, 1.0, 1.2]) * _DEG
    cal[CAL_MM][3:6] = [3e-3, 2.5e-3, 3.5e-3]
    cal[CAL_B] = [100.0, 130.0, 150.0]
    cal[CAL_MS] = [0.7 * _DEG, -0.7 * _DEG, 0.5 * _DEG, 3.0, -28.6]
    return cal


def split_calibration(cal: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """Split a 26-vector (or ``(..., 26)`` array) into ``beta, m_g, m_m, b, m_s``."""
    cal = np.asarray(cal, dtype=np.float64)
    return {
        "beta": cal[..., CAL_BETA],
        "m_g": cal[..., CAL_MG],
        "m_m": cal[..., CAL_MM],
        "b": cal[..., CAL_B],
        "m_s": cal[..., CAL_MS],
    }
