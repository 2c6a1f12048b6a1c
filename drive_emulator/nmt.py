"""NMT states and the drive's communication watchdogs (CiA 301 error control).

* Heartbeat producer (0x1017, ms): the drive's NMT state every period.
* Heartbeat consumer (0x1016:1 = node-ID << 16 | time ms): armed by the first heartbeat of
  that node (the NMT master, 0x7F), lost when none follows within the time.
* SYNC monitor: armed by the first SYNC in operational, lost when none follows within
  ``factor`` x the communication cycle period 0x1006 (µs; 0 switches it off).
"""

from __future__ import annotations

from typing import Final

from dbc.cia301 import MAX_NODE_ID

NEVER_NS: Final = 1 << 62


class Watchdogs:
    """Deadlines of the heartbeat producer, the heartbeat consumer and the SYNC monitor."""

    def __init__(self, sync_loss_factor: float) -> None:
        self.sync_loss_factor = sync_loss_factor
        self.heartbeat_period_ns = 0
        self.heartbeat_due_ns = NEVER_NS
        self.consumer_node = 0
        self.consumer_timeout_ns = 0
        self.consumer_deadline_ns = NEVER_NS
        self.master_lost = False
        self.sync_period_ns = 0
        self.sync_window_ns = 0  # how long after a SYNC the next is overdue (0: not watched)
        self.sync_deadline_ns = NEVER_NS
        self.sync_lost = False

    # -------------------------------------------------------------------------- producer
    def configure_producer(self, period_ms: int, now_ns: int) -> None:
        """0x1017 written (or reset): the next heartbeat one period from now."""
        self.heartbeat_period_ns = period_ms * 1_000_000
        self.heartbeat_due_ns = now_ns + self.heartbeat_period_ns if period_ms else NEVER_NS

    def heartbeat_sent(self, now_ns: int) -> None:
        """A heartbeat went out: schedule the next one, on the grid unless far behind."""
        due = self.heartbeat_due_ns + self.heartbeat_period_ns
        self.heartbeat_due_ns = due if due > now_ns else now_ns + self.heartbeat_period_ns

    # -------------------------------------------------------------------------- consumer
    def configure_consumer(self, entry: int) -> None:
        """0x1016:1 written (or reset): monitoring waits for the first heartbeat again."""
        node, time_ms = (entry >> 16) & MAX_NODE_ID, entry & 0xFFFF
        self.consumer_node = node if time_ms else 0
        self.consumer_timeout_ns = time_ms * 1_000_000
        self.consumer_deadline_ns = NEVER_NS
        self.master_lost = False

    def master_heartbeat(self, now_ns: int) -> bool:
        """The consumed node's heartbeat arrived; True if it had been lost."""
        self.consumer_deadline_ns = now_ns + self.consumer_timeout_ns
        was_lost, self.master_lost = self.master_lost, False
        return was_lost

    def master_expired(self, now_ns: int) -> bool:
        """The consumed heartbeat is overdue (reported once)."""
        if now_ns > self.consumer_deadline_ns:
            self.consumer_deadline_ns = NEVER_NS
            self.master_lost = True
            return True
        return False

    # ------------------------------------------------------------------------------ SYNC
    def configure_sync(self, period_us: int) -> None:
        """0x1006 written (or reset): monitoring waits for the next SYNC."""
        self.sync_period_ns = period_us * 1000
        self.sync_window_ns = round(self.sync_loss_factor * self.sync_period_ns)
        self.sync_deadline_ns = NEVER_NS

    def sync_received(self, now_ns: int, monitored: bool) -> bool:
        """A SYNC arrived; True if it had been lost."""
        self.sync_deadline_ns = (now_ns + self.sync_window_ns
                                 if monitored and self.sync_window_ns else NEVER_NS)
        if self.sync_lost:
            self.sync_lost = False
            return True
        return False

    def sync_expired(self, now_ns: int) -> bool:
        """The SYNC is overdue (reported once)."""
        if now_ns > self.sync_deadline_ns:
            self.sync_deadline_ns = NEVER_NS
            self.sync_lost = True
            return True
        return False

    def disarm(self) -> None:
        """Stop monitoring until the next heartbeat / SYNC (bus-off, leaving operational)."""
        self.consumer_deadline_ns = NEVER_NS
        self.sync_deadline_ns = NEVER_NS
