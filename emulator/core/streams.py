"""The lab's ground-truth streams: which records each subscription gets, and when.

Records are built only while someone is subscribed, and only for the topics asked for: the
per-tick and per-datagram paths pay nothing otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .arm import ArmCore
from .timing import LoopTiming, lateness_stats


@dataclass
class Subscription:
    """`joints` and `ticks` at `rate_hz`, `datagrams` as they happen."""

    id: int
    rate_hz: float
    topics: tuple[str, ...]
    arm: int | None
    next_s: float = 0.0
    wakeups_seen: int = 0
    anchored: bool = False
    outbox: list[dict[str, Any]] = field(default_factory=list)

    def wants(self, topic: str, index: int) -> bool:
        return topic in self.topics and (self.arm is None or self.arm == index)


def tick_records(subs: list[Subscription], t: float, timing: LoopTiming, arms: list[ArmCore]):
    """After each tick: the samples of every subscription whose period has come."""
    for sub in subs:
        if t + 1e-9 < sub.next_s:
            continue
        # The first sample anchors the schedule; then the rate holds on average.
        sub.next_s = (
            max(sub.next_s + 1.0 / sub.rate_hz, t) if sub.anchored else t + 1.0 / sub.rate_hz
        )
        sub.anchored = True
        if "ticks" in sub.topics:
            new = timing.wakeups - sub.wakeups_seen
            new = timing.wakeups if new < 0 else new  # the timing was reset meanwhile
            sub.wakeups_seen = timing.wakeups
            stats = lateness_stats(*timing.recent(new), timing.period_s)
            sub.outbox.append(
                {
                    "type": "ticks",
                    "t": t,
                    "wakeups": stats.pop("samples"),
                    "ticks": stats.pop("window_ticks"),
                    "missed": stats.pop("window_missed"),
                    **stats,
                }
            )
        if "joints" not in sub.topics:
            continue
        lateness = timing.lateness_s.last()
        for arm in arms:
            if sub.wants("joints", arm.index):
                sub.outbox.append(
                    {
                        "type": "joints",
                        "arm": arm.index,
                        "t": t,
                        "lateness_s": lateness,
                        **arm.ground_truth(),
                    }
                )


def datagram_records(subs: list[Subscription], arms: list[ArmCore]) -> None:
    """Each uplink datagram's schedule, as the link drew it (before it reaches firmware).

    `seq` is the datagram's number on entering the link (1, 2, …; a duplicate repeats it),
    so a lost datagram is a gap in `seq`: loss is countable from the stream alone.
    """
    for arm in arms:
        records = arm.uplink_records
        if not records:
            continue
        for sub in subs:
            if not sub.wants("datagrams", arm.index):
                continue
            for seq, entry in records:
                sub.outbox.append(
                    {
                        "type": "datagram",
                        "arm": arm.index,
                        "direction": "uplink",
                        "seq": seq,
                        "sent_s": entry.sent_s,
                        "release_s": entry.release_s,
                        "delay_s": entry.release_s - entry.sent_s,
                        "duplicate": entry.duplicate,
                    }
                )
        records.clear()


def refresh_recording(subs: list[Subscription], arms: list[ArmCore]) -> None:
    """Record uplink passages only for the arms someone subscribed `datagrams` of."""
    for arm in arms:
        wanted = any(sub.wants("datagrams", arm.index) for sub in subs)
        if wanted and arm.uplink_records is None:
            arm.uplink_records = []
        elif not wanted:
            arm.uplink_records = None
