"""Exit statuses of `soft-arm launch`, each named once (the launcher, its summary and the tests
use these names; docs/guide.md and the launcher's docstring list them)."""
from __future__ import annotations

from arm_interface.ros_params import EXIT_CONFIG

from .driver_auth import EXIT_UNTAGGED

#: the driver finished, every node exited cleanly and the bag holds every sample; or Ctrl-C
EXIT_OK = 0
#: the driver failed: an ERROR status, a non-zero exit or death by a signal
EXIT_DRIVER_FAILED = 1
#: a bad setting, before anything started (the driver's own start-up refusal keeps it too)
EXIT_BAD_SETTING = EXIT_CONFIG
#: the report failed, or no bag was written
EXIT_REPORT_FAILED = 3
#: the run is incomplete (the bag lacks samples, or no segment was controlled) or a node failed
EXIT_INCOMPLETE = 4
#: a required node exited during start-up, or the driver gave no sign of life in time
EXIT_STARTUP_FAILED = 5
#: the driver's states are not tagged with the run key (soft_arm.driver_auth)
EXIT_DRIVER_UNTAGGED = EXIT_UNTAGGED
#: the driver stalled mid-run (no heartbeat, state or status for the bound): stopped
EXIT_DRIVER_STALLED = 7

__all__ = ["EXIT_OK", "EXIT_DRIVER_FAILED", "EXIT_BAD_SETTING", "EXIT_REPORT_FAILED",
           "EXIT_INCOMPLETE", "EXIT_STARTUP_FAILED", "EXIT_DRIVER_UNTAGGED",
           "EXIT_DRIVER_STALLED"]
