"""An external driver under `soft-arm launch`: is it tagging its states with the run key?

`soft-arm launch --driver EXE` hands the driver the run key exactly as it hands it to the
simulator (environment variable ``SOFT_ARM_RUN_KEY``, arm_interface.command_auth), and each
controller its segment key. A driver that does not tag (or tags with another key) then has every
state dropped by the controllers: nothing is controlled, and in lockstep each step waits out the
command timeout. The launcher would only find out from an empty bag at the end, so while the run
goes on it watches the states itself (soft_arm.launch_monitor, one DDS reader per state topic
in the launcher's process) and stops the run with one line as soon as the verdict is clear
(:class:`TagTally`). ``--insecure`` runs without any key, as a driver that does not speak the
tags needs; the run's metrics.json then says ``"authenticated": false``.

Publisher identity is not available on this install (docs/threat_model.md), so the verdict is
taken on the messages alone: only when *no* state of the run has verified on *any* segment, and
unverified ones have come on every segment for ``settle_s``. A stranger publishing fake states
beside a driver that tags cannot end the run this way (the driver's states verify); one that
publishes on every segment before the driver's first state, and a driver slower than
``settle_s`` to start, can: the line then names the publisher count, which says so.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

#: exit status of `soft-arm launch` when the driver's states do not carry the run key's tags
EXIT_UNTAGGED = 6

INSECURE_WARNING = ("warning: --insecure: no run key; the driver's states and the controllers' "
                    "commands are not tagged, so any process on the ROS domain can steer a "
                    "segment")


@dataclass
class TagTally:
    """What the watch has seen, per segment: states whose tag verified, and those whose tag
    did not (``untagged``: an empty frame_id, the rest carried some other text). Pure: the
    verdict is tested without DDS."""

    n_segments: int
    settle_s: float = 1.0  #: how long unverified states must come with none verified, s
    verified: dict[int, int] = field(default_factory=dict)
    unverified: dict[int, int] = field(default_factory=dict)
    untagged: int = 0
    first_unverified_s: float | None = None  #: time.monotonic() of the first unverified state

    def record(self, k: int, authentic: bool, empty_frame_id: bool, now_s: float) -> None:
        """One state of segment ``k`` received at ``now_s`` (monotonic s)."""
        if authentic:
            self.verified[k] = self.verified.get(k, 0) + 1
            return
        self.unverified[k] = self.unverified.get(k, 0) + 1
        self.untagged += bool(empty_frame_id)
        if self.first_unverified_s is None:
            self.first_unverified_s = now_s

    def verdict(self, now_s: float, publishers: int | None = None) -> str | None:
        """One line when the driver's states are clearly not tagged with the run key (none
        verified on any segment, unverified ones on every segment for ``settle_s``), else
        None. ``publishers``: how many publish on segment 1's state topic, for the line."""
        if any(self.verified.values()) or self.first_unverified_s is None:
            return None
        if len([k for k, n in self.unverified.items() if n]) < self.n_segments:
            return None
        if now_s - self.first_unverified_s < self.settle_s:
            return None
        total = sum(self.unverified.values())
        how = ("an empty header.frame_id" if self.untagged == total else
               f"{self.untagged} with an empty header.frame_id, {total - self.untagged} with a "
               f"tag that does not verify" if self.untagged else "a tag that does not verify")
        who = "" if publishers is None else (
            f"; {publishers} publisher{'s' if publishers != 1 else ''} on segment 1's state topic")
        return (f"states not tagged with the run key: {total} states on all {self.n_segments} "
                f"segments, none verified ({how}{who}); the controllers drop them. Tag them "
                f"as docs/hardware_driver.md section 12 says, or run with --insecure")


def record_authentication(metrics_path: Path, authenticated: bool) -> dict:
    """Add ``"authenticated"`` to a report's metrics.json (rewritten whole, then renamed over,
    as the report writes it) and return the metrics. The report judges the bag alone and holds
    no key, so the launcher, which drew the key or not, records it."""
    metrics_path = Path(metrics_path)
    metrics = json.loads(metrics_path.read_text())
    metrics["authenticated"] = bool(authenticated)
    fd, tmp = tempfile.mkstemp(prefix=metrics_path.name + ".", suffix=".tmp",
                               dir=metrics_path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(metrics, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, metrics_path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return metrics
