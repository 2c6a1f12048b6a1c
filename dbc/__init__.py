"""The bus contract of the servo broaching machine.

The DBC (`DBC_PATH`) describes every frame on the bus, the EDS (`EDS_PATH`)
the object dictionary of the emulated CiA 402 drive; `load_contract` compiles a
fast codec per frame and the bus-load functions say what a schedule costs.
"""

from dbc.busload import (
    BusLoad,
    BusLoadRow,
    ScheduledFrame,
    bus_load,
    default_schedule,
    frame_bits_nominal,
    frame_bits_worst_case,
)
from dbc.codec import FrameCodec, Number
from dbc.contract import (
    CONTROLLER_NODE_ID,
    DBC_PATH,
    EDS_PATH,
    LIFT_NODE_ID,
    MAIN_NODE_ID,
    NODE_FRAME_KINDS,
    Contract,
    load_contract,
)
from dbc.errors import CodecError, ContractError

__all__ = [
    "CONTROLLER_NODE_ID",
    "DBC_PATH",
    "EDS_PATH",
    "LIFT_NODE_ID",
    "MAIN_NODE_ID",
    "NODE_FRAME_KINDS",
    "BusLoad",
    "BusLoadRow",
    "CodecError",
    "Contract",
    "ContractError",
    "FrameCodec",
    "Number",
    "ScheduledFrame",
    "bus_load",
    "default_schedule",
    "frame_bits_nominal",
    "frame_bits_worst_case",
    "load_contract",
]
