"""Array layout shared by the compiled rod kernels (Till, Aloi & Rucker 2019): the column
constants of every array the Python layer (simulator.py) hands to the kernels, the status codes
and the fastmath flags. No code; every kernel module imports its columns from here.

Stage points. The rod has N intervals; interval j (node j-1 -> node j, j = 1..N) has 5 *stage
points* (rows ``5 (j-1) + k``): k = 0..3 are the RK4 stages (s_{j-1}, s_{j-1} + ds/2 twice, s_j)
and k = 4 (END_NODE) is the end node s_j itself (evaluated on the RK4 result, used to report node
j and for the tip condition). Each stage point keeps its own BDF history, so every stage has an
exact time history.

State vector y (N_STATE = 19): p (3, global, m), h (4, unit quaternion w,x,y,z: local ->
global), n (3, N), m (3, N m) global internal force/moment, q (3, m/s), w (3, rad/s) local
velocities.

Stage values X (N_STAGE_VALUES = 12): v - v* (3), u (3, 1/m), q (3, m/s), w (3, rad/s) at each
stage point. The history keeps v - v* rather than v: with v_z ~ 1 and c0 ~ 1e4/s the BDF rate
c0 v + v_h would lose c0 * eps to cancellation, which sets a residual floor above the tolerance
at small dt. The 6-column blocks of the constitutive law (SD_INV, SD_RC, SD_ACTC, SD_ACTG) and of
the actuation follow the first six of these columns: X_V (shear/extension), X_U
(bending/torsion).
"""
from __future__ import annotations

# fastmath without nnan/ninf: NaN checks must survive optimisation.
_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}

STAGES_PER_INTERVAL = 5
END_NODE = 4  # stage point k of an interval's end node

# ---- state vector y (N_STATE columns; node states ynodes (N+1, N_STATE)) -----------------------
Y_P = 0  # 3: position p, global, m
Y_H = 3  # 4: unit quaternion h (w, x, y, z), local -> global
Y_N = 7  # 3: internal force n, global, N
Y_M = 10  # 3: internal moment m, global, N m
Y_Q = 13  # 3: velocity q, local, m/s
Y_W = 16  # 3: angular velocity w, local, rad/s
N_STATE = 19

# ---- stage values X (N_STAGE_VALUES columns; xs, xc, xp, xt (5N, N_STAGE_VALUES)) --------------
X_V = 0  # 3: v - v* (v* = e_z), dimensionless
X_U = 3  # 3: u, 1/m
X_Q = 6  # 3: q, m/s
X_W = 9  # 3: w, rad/s
N_STAGE_VALUES = 12

# ---- 6-vectors of force then moment: base wrench z (scaled), tip residual, external load ext ---
W_N = 0  # 3: force (N; N/m for ext)
W_M = 3  # 3: moment (N m; N m/m for ext)
N_WRENCH = 6

# ---- actuation per node act (N+1, N_ACT) and per stage point sact (5N, N_ACT) ------------------
ACT_OFFSET = 0  # 6: offset a0 (X_V, X_U blocks)
ACT_STRAIN_GAIN = 6  # 6: gain on the strain
ACT_RATE_GAIN = 12  # 6: gain on the strain rate
N_ACT = 18

# ---- static section properties per stage point (SP columns) ------------------------------------
SP_KSE = 0  # 3: shear/extension stiffness diag, N
SP_KBT = 3  # 3: bending/torsion stiffness diag, N m^2
SP_BSE = 6  # 3: damping, N s
SP_BBT = 9  # 3: N m^2 s
SP_RHOA = 12  # mass per length, kg/m
SP_RHOJ = 13  # 3: rho diag(I, I, 2I), kg m
SP_DRAG = 16  # 3: 1/2 rho_w D c, kg/m^2
SP_WEIGHT = 19  # 3: (rho - rho_w) A g, N/m (global)
N_SP = 22

# ---- per-step stage data (SD columns), built by prepare() --------------------------------------
SD_INV = 0  # 6: 1 / (K + c0 B [+ P + c0 D])
SD_RC = 6  # 6: constant part of the constitutive right-hand side
SD_XH = 12  # 12: BDF history terms of v, u, q, w (X columns)
SD_RHOA = 24
SD_RHOJ = 25  # 3
SD_DRAG = 28  # 3
SD_FC = 31  # 3: constant global distributed force, N/m
SD_LC = 34  # 3: constant global distributed moment, N m/m
SD_ACTC = 37  # 6: distributed_load actuation: constant local part
SD_ACTG = 43  # 6: distributed_load actuation: gain on the strain
N_SD = 49

# ---- parameter vector (PRM) --------------------------------------------------------------------
P_C0 = 0
P_DS = 1
P_SCALE_N = 2  # EI/L^2 of the base section, N
P_SCALE_M = 3  # EI/L, N m
P_TIP_F = 4  # 3, global N
P_TIP_M = 7  # 3, global N m
P_TIP_MASS = 10
P_GRAVITY = 11  # 3
P_LOAD_SCALE = 14  # homotopy parameter lambda in [0, 1]
P_DIST = 15  # 1.0: distributed_load actuation model
P_STRAIN_PROFILE = 16  # 1.0: node commands act as active strains (stage_actuation)
N_PRM = 17

# ---- kernel status codes (errors.SolveStatus) --------------------------------------------------
CONVERGED = 0
MAX_ITERATIONS = 1
NOT_FINITE = 2
SINGULAR = 3
STALLED = 4
