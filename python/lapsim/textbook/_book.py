"""The textbook's printed inputs and figures, and the English units it uses.

Everything here is data copied from the seed chapters
(``../shared/seeds/textbook-engine-and-vehicle-dynamics.txt``); the computations are in
``_examples``. Units: SI unless the name says otherwise.
"""

from __future__ import annotations

import math

from ..units import RPM

# English units of Chapter 3 and Ex. 4.5, in SI.
POUND_KG = 0.45359237
HOUR_S = 3600.0
PSI_PA = 6894.757293168
FOOT_POUND_NM = 1.3558179483314004
INCH_HG_PA = 3386.389
MPH_M_S = 0.44704
RPM_RAD_S = RPM
DEG_RAD = math.pi / 180.0

# ------------------------------------------------------------------ Ex. 4.1 and Ex. 4.3's car
# Ex. 4.3 (and its MATLAB listing): m = 2000 kg, g = 9.8, f = 0.02, rho = 1.202, Cd = 0.4, A = 2,
# u_i = 12 m/s, F_b = 2000 N; Problem 2 brakes with 1000 N.
EX4_3 = {"m": 2000.0, "g": 9.8, "f": 0.02, "rho": 1.202, "C_d": 0.4, "A": 2.0, "u_i": 12.0}
EX4_3_BRAKE_FORCE = 2000.0
EX4_3_STOPPING_TIME = 9.89            # s, printed (Eq. 4.16 with the drag at the mean speed)
PROBLEM4_2_BRAKE_FORCE = 1000.0

# Problem 1 of Chapter 4: a FWD car, 600 N.m on the front axle at 0.3 m; (b) a 5 % slope
# with sin = 0.05 and cos = 1. The book prints no answers; the hand solutions follow.
PROBLEM4_1 = {"m": 1000.0, "h": 0.6, "a": 1.0, "b": 1.5, "f": 0.02, "g": 10.0, "r_w": 0.3, "T_drive": 600.0}
PROBLEM4_1_SLOPE = 0.05
PROBLEM4_1_SLIPPERY_MU = 0.3          # not in the problem: a wet or icy road, where the front axle slips

# Table 4.2's procedure needs two coast-downs; the book prints no speeds. 10 km/h bands
# (SAE J2263 uses such bands) at high and low speed.
COAST_DOWN_HIGH_KMH = (100.0, 90.0)
COAST_DOWN_LOW_KMH = (20.0, 10.0)

# ------------------------------------------------------------------ Ex. 4.5
EX4_5_FRONT_AXLE_LOAD = 8000.0        # N
EX4_5_REAR_AXLE_LOAD = 6000.0         # N
EX4_5_WHEELBASE = 2.5                 # m
EX4_5_TURN_RADIUS = 200.0             # m
EX4_5_SPEED = 24.56                   # m/s, the book's 55 mph
EX4_5_GRAVITY = 9.81                  # the book's conversion of K'_us (deg/g) to K_us
# Tyre table: vertical load per tyre (N) -> cornering stiffness per tyre (N/deg).
TYRE_LOAD_N = (1500.0, 2000.0, 2500.0, 3000.0, 3500.0, 4000.0)
TYRE_CORNERING_STIFFNESS_N_PER_DEG = (502.0, 656.0, 787.0, 903.0, 1014.0, 1100.0)
EX4_5_PRINTED = {
    "ackermann_angle_deg": 0.716,
    "understeer_gradient_deg_per_g": 0.3141,
    "characteristic_speed_m_s": 66.9,
    "lateral_acceleration_gain_per_rad": 212.7,
    "yaw_velocity_gain_per_s": 8.6586,
}

# ------------------------------------------------------------------ Ex. 4.8 / 4.9
# Normalised quarter car (after Eq. 4.64): rho = m_s/m_us, w1 = sqrt(k_us/m_us),
# w2 = sqrt(k_s/m_s), zeta1 = c_us/(2 m_us w1), zeta2 = c_s/(2 m_s w2).
QUARTER_CAR = {"rho": 10.0, "w1": 20.0 * math.pi, "w2": 2.0 * math.pi, "zeta1": 0.0, "zeta2": 0.3}
EX4_8_PRINTED_PEAKS_HZ = (1.0, 10.0)  # "the peaks at w2 = 2 pi rad/s (1 Hz) ... w1 = 20 pi rad/s (10 Hz)"
EX4_9_ZETA1 = 0.02
EX4_9_W2_HZ = tuple(round(0.1 * i, 1) for i in range(1, 21))
EX4_9_ROAD_AMPLITUDE = 1.65e-5        # A, in the listing (ft in the text)
EX4_9_SPEED = 80.0                    # u0, ft/s
EX4_9_WEIGHT_TYRE = 5.0e4             # r1, on x1_rms^2
EX4_9_WEIGHT_STROKE = 5.0e3           # r2, on x3_rms^2

# ------------------------------------------------------------------ Ex. 3.2 (Table 3.1, 600 rpm)
TABLE_3_1 = {
    "K_theta": 20.0,     # (lb/h)/deg
    "tau_P": 0.21,       # s
    "K_P": 0.776,        # psi/s per lb/h
    "G_P": 13.37,        # ft.lbf/psi
    "G_delta": 10.0,     # ft.lbf/deg
    "T": 0.033,          # s, sampling period (IP delay 2T, not in Eq. 3.12)
    "tau_R": 3.98,       # s
    "K_R": 67.2,         # rpm/(ft.lbf s)
    "K_N": 0.08,         # (lb/h)/rpm
    "G_f": 36.6,         # ft.lbf/lbm
}
