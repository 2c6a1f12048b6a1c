"""Reduced-order plant of the broaching machine (DESIGN §5): pure functions and parameters.

No CAN and no CiA 402 here: the drive emulator feeds torque commands in and reads the
mechanical state out.
"""

from drive_emulator.plant.axis import MAX_SUBSTEP_S, AxisModel
from drive_emulator.plant.checks import PlantError, PlantParameterError
from drive_emulator.plant.cutting import (
    CuttingLoad,
    cutting_force_n,
    nominal_tooth_forces_n,
    tooth_forces_n,
)
from drive_emulator.plant.handover import PayloadHandover, PayloadSide
from drive_emulator.plant.params import (
    BROACH_KG,
    AxisParams,
    BroachParams,
    MotorParams,
    WorkpieceParams,
    lift_axis_params,
    main_axis_params,
)
from drive_emulator.plant.variation import PlantVariation

__all__ = [
    "BROACH_KG",
    "MAX_SUBSTEP_S",
    "AxisModel",
    "AxisParams",
    "BroachParams",
    "CuttingLoad",
    "MotorParams",
    "PayloadHandover",
    "PayloadSide",
    "PlantError",
    "PlantParameterError",
    "PlantVariation",
    "WorkpieceParams",
    "cutting_force_n",
    "lift_axis_params",
    "main_axis_params",
    "nominal_tooth_forces_n",
    "tooth_forces_n",
]
