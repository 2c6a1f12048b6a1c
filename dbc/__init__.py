"""The bus contract of the servo broaching machine.

The machine description (`MACHINE_PATH`, `load_machine`) is the one source of the axes, the
bus and the cycle; the DBC (`DBC_PATH`) describing every frame on the bus is written from it,
the EDS (`EDS_PATH`) is the object dictionary of the emulated CiA 402 drive; `load_contract`
compiles a fast codec per frame and the bus-load functions say what a schedule costs.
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
from dbc.contract import DBC_PATH, EDS_PATH, Contract, contract_for, load_contract
from dbc.errors import CodecError, ContractError, DescriptionError
from dbc.machine import AxisSpec, MachineDescription
from dbc.machine_file import MACHINE_PATH, load_machine
from dbc.scaling import AxisScaling

__all__ = [
    "DBC_PATH",
    "EDS_PATH",
    "MACHINE_PATH",
    "AxisScaling",
    "AxisSpec",
    "BusLoad",
    "BusLoadRow",
    "CodecError",
    "Contract",
    "ContractError",
    "DescriptionError",
    "FrameCodec",
    "MachineDescription",
    "Number",
    "ScheduledFrame",
    "bus_load",
    "contract_for",
    "default_schedule",
    "frame_bits_nominal",
    "frame_bits_worst_case",
    "load_contract",
    "load_machine",
]
