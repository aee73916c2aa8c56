"""What RodSimulator reports of its committed state (the observers of the rod, apart from its
stepping): node strains and rates, pose, internal wrench, velocities, base wrench, sections and
mass. Node arrays have N+1 rows (node 0 = clamped base); every property returns a copy.
"""
from __future__ import annotations

import numpy as np

from arm_interface.description import section_properties

from . import kernel_layout as lay


def quat_to_rot(h: np.ndarray) -> np.ndarray:
    """(M, 4) unit quaternions (w, x, y, z) -> (M, 3, 3) rotation matrices."""
    w, x, y, z = h[:, 0], h[:, 1], h[:, 2], h[:, 3]
    r = np.empty((h.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


class RodOutputs:
    """Read-only views of RodSimulator's state (mixin; the arrays are RodSimulator's: _xc, _xt
    (5N, N_STAGE_VALUES) stage history, _y (N+1, N_STATE) node states, _z (6,) scaled base
    wrench, _sp (5N, N_SP) sections in force, _stage_scale (5N,) A/A0, _node_rows (N+1,) the
    stage row reporting each node)."""

    @property
    def strains(self) -> np.ndarray:
        """(N+1, 6) [v, u] local, at the nodes (v dimensionless, u 1/m)."""
        x = self._xc[self._node_rows, lay.X_V:lay.X_U + 3].copy()
        x[:, lay.X_V + 2] += 1.0  # the history keeps v - v*, v* = e_z
        return x

    @property
    def strain_rates(self) -> np.ndarray:
        """(N+1, 6) BDF-alpha rates of the strains, 1/s (v_t) and 1/(m s) (u_t)."""
        return self._xt[self._node_rows, lay.X_V:lay.X_U + 3].copy()

    @property
    def positions(self) -> np.ndarray:
        """(N+1, 3) backbone positions p, global, m."""
        return self._y[:, lay.Y_P:lay.Y_P + 3].copy()

    @property
    def quaternions(self) -> np.ndarray:
        """(N+1, 4) unit quaternions (w, x, y, z) of R (local -> global)."""
        return self._y[:, lay.Y_H:lay.Y_H + 4].copy()

    @property
    def rotations(self) -> np.ndarray:
        """(N+1, 3, 3) rotation matrices R (columns: local axes in the global frame)."""
        return quat_to_rot(self._y[:, lay.Y_H:lay.Y_H + 4])

    @property
    def internal_force(self) -> np.ndarray:
        """(N+1, 3) n, global, N."""
        return self._y[:, lay.Y_N:lay.Y_N + 3].copy()

    @property
    def internal_moment(self) -> np.ndarray:
        """(N+1, 3) m, global, N m."""
        return self._y[:, lay.Y_M:lay.Y_M + 3].copy()

    @property
    def velocities(self) -> np.ndarray:
        """(N+1, 3) q, local, m/s."""
        return self._y[:, lay.Y_Q:lay.Y_Q + 3].copy()

    @property
    def angular_velocities(self) -> np.ndarray:
        """(N+1, 3) w, local, rad/s."""
        return self._y[:, lay.Y_W:lay.Y_W + 3].copy()

    @property
    def base_wrench(self) -> np.ndarray:
        """(6,) n(0) N, m(0) N m, global (the shooting unknowns, unscaled)."""
        z = self._z.copy()
        z[lay.W_N:lay.W_N + 3] *= self._prm[lay.P_SCALE_N]
        z[lay.W_M:lay.W_M + 3] *= self._prm[lay.P_SCALE_M]
        return z

    @property
    def area_scale(self) -> np.ndarray:
        """(N+1,) A/A0 = 1/|v| at the nodes, from the plant's own stretch (the sections in force
        for the next step)."""
        return self._stage_scale[self._node_rows].copy()

    @property
    def total_mass(self) -> float:
        """Mass of the rod, kg: the integral of the mass per reference length over the reference
        length (RK4 stage weights, exact for the linear taper's quadratic rho A0), plus the tip
        mass."""
        rho_a = self._sp[:, lay.SP_RHOA].reshape(self._n, lay.STAGES_PER_INTERVAL)
        per_interval = (rho_a[:, 0] + 2.0 * rho_a[:, 1] + 2.0 * rho_a[:, 2] + rho_a[:, 3]) / 6.0
        return float(per_interval.sum() * self._arm.ds + self._arm.tip_mass)

    def section_properties_at_nodes(self):
        """arm_interface SectionProperties at the nodes 0..N with the current area scale."""
        scale = self.area_scale
        s = self._arm.arc_length(np.arange(self._n + 1))
        return section_properties(self._arm.material, self._arm.radius(s), self._tau, scale)
