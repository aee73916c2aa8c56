"""What every node does with a message before it acts on it (imports no ROS).

DESIGN.md section 6, "Any bytes, no harm": a subscription survives any message. A node's
callback is wrapped by :func:`guarded`, so no exception a message provokes leaves it; what is
rejected is counted per kind in :class:`Rejections` (published on /diagnostics by the node).
A tagged message proves who sent it, not when: :class:`Freshness` keeps, per peer and topic,
the newest stamp accepted in this run, so a replayed genuine message (a valid tag on a stamp
not newer than that) is rejected instead of acted on.
"""
from __future__ import annotations

from collections import Counter
from typing import Callable, Hashable

#: the kinds of rejection a node counts (each node uses the ones that apply to it)
MALFORMED = "malformed"  #: bytes that are not the message the topic carries, or cannot be read
UNTAGGED = "auth"  #: a tag that does not verify under the peer's key
REPLAYED = "replay"  #: a valid tag on a stamp not newer than the newest accepted
LAYOUT = "layout"  #: a well-formed message of the wrong layout (names, lengths, nodes)
NONFINITE = "nonfinite"  #: NaN or Inf values


class Rejections:
    """Per-kind counts of one node's rejected messages (``kind`` -> count)."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()
        self._published_total = 0

    def add(self, kind: str) -> int:
        """Count one rejection of ``kind``; returns the count of that kind so far."""
        self.counts[kind] += 1
        return self.counts[kind]

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def unpublished(self) -> bool:
        """Whether rejections were counted since the last :meth:`published`."""
        return self.total != self._published_total

    def published(self) -> None:
        self._published_total = self.total

    def as_values(self, kinds: tuple[str, ...] = ()) -> dict[str, int]:
        """``{"rejected_<kind>": count}`` for ``kinds`` (always listed) and every counted kind,
        plus ``rejected_messages``, the total."""
        values = {f"rejected_{k}": self.counts.get(k, 0) for k in kinds}
        values.update({f"rejected_{k}": v for k, v in sorted(self.counts.items())})
        values["rejected_messages"] = self.total
        return values


class Freshness:
    """The newest stamp (ns) accepted per (peer, topic) key in this run.

    ``is_fresh(key, stamp)`` is whether a message is newer than every one accepted under
    ``key``; ``accept(key, stamp)`` records one that was acted on. A receiver checks freshness
    only for tagged messages: an untagged stamp proves nothing, and checking it would let a
    stranger's far-future stamp lock the genuine sender out."""

    def __init__(self) -> None:
        self._newest: dict[Hashable, int] = {}

    def newest(self, key: Hashable) -> int | None:
        return self._newest.get(key)

    def is_fresh(self, key: Hashable, stamp_ns: int) -> bool:
        newest = self._newest.get(key)
        return newest is None or stamp_ns > newest

    def accept(self, key: Hashable, stamp_ns: int) -> None:
        newest = self._newest.get(key)
        if newest is None or stamp_ns > newest:
            self._newest[key] = int(stamp_ns)


def guarded(callback: Callable[..., None], on_error: Callable[[BaseException], None]
            ) -> Callable[..., None]:
    """``callback`` for a subscription: any exception a message provokes in it goes to
    ``on_error`` (which counts and logs it) instead of out of the executor, where it would end
    the node. KeyboardInterrupt and SystemExit still pass (they are no Exception)."""
    def call(*args) -> None:
        try:
            callback(*args)
        except Exception as exc:  # noqa: BLE001 - whatever a message provokes, the node lives
            on_error(exc)
    call.__wrapped__ = callback  # type: ignore[attr-defined]
    return call
