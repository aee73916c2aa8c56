"""Typed solver outcomes and errors of the rod simulator (imports no ROS, no numba)."""
from __future__ import annotations

import enum


class SolveStatus(enum.IntEnum):
    """Outcome of one shooting solve. The integer values are the kernel's status codes."""

    CONVERGED = 0
    MAX_ITERATIONS = 1  #: Newton/LM ran out of iterations above tolerance
    NOT_FINITE = 2  #: NaN or inf in the residual (bad load, blown-up state)
    SINGULAR_JACOBIAN = 3  #: the shooting Jacobian could not be factorised
    STALLED = 4  #: Levenberg-Marquardt could not reduce the residual any more

    @property
    def reason(self) -> str:
        return _REASONS[self]


_REASONS = {
    SolveStatus.CONVERGED: "converged",
    SolveStatus.MAX_ITERATIONS: "maximum iterations reached above tolerance",
    SolveStatus.NOT_FINITE: "non-finite residual (NaN/inf in loads or state)",
    SolveStatus.SINGULAR_JACOBIAN: "singular shooting Jacobian",
    SolveStatus.STALLED: "Levenberg-Marquardt stalled (no residual decrease)",
}


class SimulatorError(Exception):
    """Base class of the simulator's errors."""


class InputError(SimulatorError, ValueError):
    """An input array has the wrong shape, or a parameter is out of range."""


class SolverError(SimulatorError):
    """A time step (or static solve) did not converge, even after retries.

    Attributes: step (index of the step that failed, -1 for a static solve), time (s, the time the
    step was to reach), residual (scaled, dimensionless), iterations (of the last attempt),
    reason (text), status (SolveStatus of the last attempt), retries (attempts made).
    """

    def __init__(self, *, step: int, time: float, residual: float, iterations: int, reason: str,
                 status: SolveStatus = SolveStatus.MAX_ITERATIONS, retries: int = 0):
        self.step = int(step)
        self.time = float(time)
        self.residual = float(residual)
        self.iterations = int(iterations)
        self.reason = str(reason)
        self.status = status
        self.retries = int(retries)
        what = "static solve" if self.step < 0 else f"step {self.step}"
        super().__init__(
            f"rod solver failed at {what} (t = {self.time:.6g} s): {self.reason}; "
            f"residual = {self.residual:.3e}, iterations = {self.iterations}, "
            f"retries = {self.retries}")
