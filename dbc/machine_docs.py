"""The reference of the machine description file (``docs/machine.md``), generated.

``python -m dbc`` rewrites its generated block together with the DBC; a test keeps both up
to date. Descriptions are the dataclasses' own (:mod:`dbc.machine`), ranges the checks of
their ``__post_init__`` in words.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

from dbc.machine import MachineDescription
from dbc.machine_file import TABLES
from dbc.toml_docs import Reference

DOCS_PATH: Final = Path(__file__).resolve().parents[1] / "docs" / "machine.md"
BEGIN: Final = "<!-- BEGIN GENERATED REFERENCE: python -m dbc -->"
END: Final = "<!-- END GENERATED REFERENCE -->"
_POSITIVE, _NON_NEGATIVE = "> 0", ">= 0"

RANGES: Final = {
    "MachineDescription": {"axes": "unique names and node-IDs, not the controller's; at most "
                                   "one cutting axis; no two PDOs on one COB-ID"},
    "BusSpec": {"sync_period_us": "250..10000", "compute_offset_us": "0..10000",
                "bitrate_bit_s": "10000..1000000",
                "controller_node_id": "1..127", "controller_heartbeat_ms": "1..65535",
                "drive_heartbeat_ms": "1..65535", "master_heartbeat_timeout_ms": "0..65535",
                "drive_heartbeat_timeout_ms": "1..65535"},
    "AxisSpec": {"name": "an identifier", "node_id": "1..127",
                 "soft_limits_m": "low < high, park_m and every move inside",
                 "max_speed_m_s": _POSITIVE, "following_error_limit_m": _POSITIVE,
                 "quick_stop_deceleration_m_s2": _POSITIVE,
                 "tpdos": "one maps statusword and position_actual at transmission type 1",
                 "rpdos": "a synchronous one maps controlword and the mode's target",
                 "moves": "one per step, in cycle order, the last to park_m",
                 "cutting": "cst only"},
    "AxisScaling": dict.fromkeys(("encoder_increments", "feed_um", "rated_torque_mnm",
                                  "encoder_motor_revs", "gear_motor_revs", "gear_shaft_revs",
                                  "feed_shaft_revs"), _POSITIVE),
    "PdoSpec": {"number": "1..512 (a cob_id past 4)", "objects": "at most 64 bits",
                "transmission_type": "0..240, 254, 255", "cob_id": "an 11-bit CAN-ID",
                "event_timer_ms": "0..65535", "inhibit_time_100us": "0..65535"},
    "HomingSpec": {"method": "-128..127"},
    "IoBits": {"clamp_valve_bit": "0..31", "clamp_sensor_bit": "0..31"},
    "SdoWrite": {"index": "0..0xFFFF", "subindex": "0..0xFF", "size": "1, 2 or 4"},
    "StepSpec": {"code": "0..255, not 0, 1, 10, 11, 12", "dwell_s": _NON_NEGATIVE},
    "ProfileSpec": dict.fromkeys(("velocity_m_s", "acceleration_m_s2", "jerk_m_s3"),
                                 _POSITIVE),
    "CycleSpec": {"steps": "unique names and codes", "clamp_timeout_s": _NON_NEGATIVE},
}
"""The range of each checked field, by class name."""

REFERENCE: Final = Reference(MachineDescription, TABLES, BEGIN, END, ranges=RANGES)


def render_docs(existing: str) -> str:
    """``existing`` with its generated block replaced (appended when it has none)."""
    return REFERENCE.render(existing, None)
