"""Slot layouts of the flight kernels' arrays: the state x, the control vector u, the aux outputs.

x (N_STATE = 18): r^L (E, N, Up from the runway origin, m), V^L (m/s), C_B^L (9, row-major),
ω (body rate relative to L in B, rad/s). u: throttle 0…1, δE, δA, δR (rad, LaRCsim signs),
brake 0…1, then the static-friction anchors of the gear (sim.gear), 3 slots per wheel; a
5-element control vector (trim, the linearisations) has no anchors.
"""

from __future__ import annotations

from sim.aircraft import MAX_WHEELS

N_STATE = 18
(X_THR, X_DE, X_DA, X_DR, X_BRAKE) = range(5)
#: the run's control vector continues with the static-friction anchors, 3 slots per wheel
#: (E, N of the anchor in m, set flag); a 5-element control vector means no anchors
X_ANC0 = 5
N_U = X_ANC0 + 3 * MAX_WHEELS
# aux outputs of the derivative
(A_ALPHA, A_BETA, A_TAS, A_GROUND, A_ALPHADOT) = range(5)
N_AUX = 5
