"""Solving and recovering RodSimulator's steps: the retries of a time step that does not converge
(other warm starts, then backward-Euler sub-steps) and the static equilibrium (load-stepping
homotopy, sections following their own stretch). The time scheme itself is simulator.py's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernel_layout as lay
from .errors import SolverError, SolveStatus
from .kernel import commit_static

#: sub-step counts tried (backward Euler) when a step does not converge
_SUBSTEP_RETRIES = (2, 4, 8)
#: load-stepping homotopies tried when a static solve does not converge
_LOAD_STEPS = (4, 16, 64)


@dataclass
class StepReport:
    """Outcome of one solve. residual is the scaled max-norm tip residual (dimensionless)."""

    status: SolveStatus
    iterations: int
    residual: float
    sweeps: int
    retries: int
    time: float


class RodSolve:
    """Retries and statics of RodSimulator (mixin; uses its _run, snapshot, restore,
    _update_sections and the arrays they work on)."""

    @property
    def _retry_iterations(self) -> int:
        return max(3 * self.max_iterations, 50)

    def _bad_inputs(self) -> str | None:
        """Name of the first non-finite input, if any (checked only after a failure)."""
        checks = (("tip load", self._prm[lay.P_TIP_F:lay.P_TIP_MASS + 1]),
                  ("actuation", self._act[1:]), ("external load", self._ext[1:]))
        for name, a in checks:
            if not np.all(np.isfinite(a)):
                return name
        return None

    def _retry_step(self, status, it, sweeps, res):
        bad = self._bad_inputs() if status == lay.NOT_FINITE else None
        if bad is not None:
            raise SolverError(step=self._step_index + 1, time=self._time + self._dt,
                              residual=res, iterations=it,
                              reason=f"non-finite input ({bad}); not retried",
                              status=SolveStatus(status), retries=0)
        total_sweeps = sweeps
        retries = 0
        # the same scheme from the other warm starts first: the sub-steps below are backward
        # Euler, whose damping rate is not the BDF-alpha rate a controller feeds forward (shear
        # on a plant with 0.7 E: where a linear warm start converges, the sub-steps answered with
        # twice the reference's shear; tests/unit/test_robustness.py)
        for warm_start in range(min(self.extrapolate, 1), -1, -1):
            retries += 1
            status, it, sweeps, res = self._run(self._coef, self._retry_iterations, warm_start)
            total_sweeps += sweeps
            if status == lay.CONVERGED:
                return status, it, total_sweeps, res, retries
        saved = self.snapshot()
        for n_sub in _SUBSTEP_RETRIES:
            retries += 1
            self.restore(saved)
            h = self._dt / n_sub
            coef = np.array([1.0 / h, -1.0 / h, 0.0, 0.0])
            start = self._xc.copy()
            ok = True
            for _ in range(n_sub):
                self._nhist[0] = 0
                status, it, sweeps, res = self._run(coef, self._retry_iterations, 0)
                total_sweeps += sweeps
                if status != lay.CONVERGED:
                    ok = False
                    break
            if ok:
                self._xp[:] = start
                self._zhist[1:] = saved.arrays["_zhist"][:2]
                self._nhist[0] = saved.arrays["_nhist"][0] + 1
                self._jstate[0] = 0
                return status, it, total_sweeps, res, retries
        self.restore(saved)
        raise SolverError(step=self._step_index + 1, time=self._time + self._dt, residual=res,
                          iterations=it, reason=SolveStatus(status).reason,
                          status=SolveStatus(status), retries=retries)

    def _static_attempt(self, lam: float, max_iter: int):
        self._prm[lay.P_LOAD_SCALE] = lam
        zeros = np.zeros(4)
        status, it, sweeps, res = self._run(zeros, max_iter, 0)
        return status, it, sweeps, res

    def solve_static(self, max_section_rounds: int = 50) -> StepReport:
        """Equilibrium with no inertia and no damping (c0 = 0, no history), warm-started from the
        current base wrench; falls back to load stepping (4, 16, 64 steps). The sections follow
        the equilibrium's own stretch: the solve is repeated with the sections of the last
        solution until they change by less than 1e-14 (a fixed point; at most
        max_section_rounds). Sets the history so that the following step() starts at rest from
        this equilibrium. Time is unchanged."""
        rep = self._solve_static_once()
        for _ in range(max_section_rounds):
            before = self._stage_scale.copy()
            self._update_sections()
            if np.max(np.abs(self._stage_scale - before)) < 1e-14:
                break
            again = self._solve_static_once()
            rep = StepReport(again.status, again.iterations, again.residual,
                             rep.sweeps + again.sweeps, rep.retries + again.retries, self._time)
        self.last_report = rep
        return rep

    def _solve_static_once(self) -> StepReport:
        """One static solve with the sections in force (solve_static)."""
        saved = self.snapshot(with_sections=False)
        total_sweeps = 0
        retries = 0
        try:
            status, it, sweeps, res = self._static_attempt(1.0, self.max_iterations)
            total_sweeps += sweeps
            for n_load in _LOAD_STEPS:
                if status == lay.CONVERGED or self._bad_inputs() is not None:
                    break
                retries += 1
                self.restore(saved)
                self._z[:] = 0.0
                self._jstate[0] = 0
                for k in range(1, n_load + 1):
                    status, it, sweeps, res = self._static_attempt(k / n_load,
                                                                   self._retry_iterations)
                    total_sweeps += sweeps
                    if status != lay.CONVERGED:
                        break
        finally:
            self._prm[lay.P_LOAD_SCALE] = 1.0
        if status != lay.CONVERGED:
            self.restore(saved)
            bad = self._bad_inputs()
            reason = SolveStatus(status).reason if bad is None else f"non-finite input ({bad})"
            raise SolverError(step=-1, time=self._time, residual=res, iterations=it,
                              reason=reason, status=SolveStatus(status), retries=retries)
        # advance() committed a dynamic-style history; make it a state at rest
        commit_static(self._xs, self._xc, self._xp, self._xt, self._n)
        self._zhist[:] = self._z
        self._nhist[0] = 3
        return StepReport(SolveStatus(status), it, res, total_sweeps, retries, self._time)

