"""CAN acceptance filters with python-can's matching rules, fast for whole standard IDs.

python-can matches ``can_filters`` frame by frame in Python (``BusABC._matches_filters``).
A CAN controller's acceptance filters are usually a list of whole 11-bit IDs; for those this
answers with one set lookup, and for any other filter set it falls back to python-can's own
matching, so both always agree.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Final

import can

STANDARD_ID_MASK: Final = 0x7FF


def exact_standard_ids(filters: Iterable[Any]) -> frozenset[int] | None:
    """The standard IDs ``filters`` accept, when each filter names whole 11-bit IDs.

    None when a filter masks part of the 11 ID bits (it matches ranges): such filters are
    matched frame by frame. A filter for extended frames only, or whose ID has bits above the
    11 under its mask, accepts no standard frame.
    """
    ids: set[int] = set()
    for spec in filters:
        can_id, mask = spec["can_id"], spec["can_mask"]
        if mask & STANDARD_ID_MASK != STANDARD_ID_MASK:
            return None
        if spec.get("extended") is True or can_id & mask & ~STANDARD_ID_MASK:
            continue
        ids.add(can_id & STANDARD_ID_MASK)
    return frozenset(ids)


def standard_id_filters(ids: Iterable[int]) -> list[can.typechecking.CanFilter]:
    """python-can filters that accept exactly the standard frames with these IDs."""
    return [{"can_id": cob_id, "can_mask": STANDARD_ID_MASK, "extended": False}
            for cob_id in sorted(set(ids))]


class AcceptanceFilter:
    """The filters of one bus: :meth:`accepts` says whether a frame passes them.

    Attributes:
        standard_ids: the standard IDs accepted, when the filters name whole IDs (a data or
            remote frame with a standard ID passes exactly when its ID is in it); else None.
    """

    __slots__ = ("_bus", "standard_ids")

    def __init__(self, bus: can.BusABC, filters: can.typechecking.CanFilters | None) -> None:
        self._bus = bus
        self.standard_ids = exact_standard_ids(filters) if filters else None

    def accepts(self, msg: can.Message) -> bool:
        """Whether ``msg`` passes the bus's filters (python-can's rules)."""
        ids = self.standard_ids
        if ids is not None and not msg.is_extended_id and not msg.is_error_frame:
            return msg.arbitration_id in ids
        return self._bus._matches_filters(msg)
