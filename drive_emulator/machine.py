"""The emulated drives of a machine description: one :class:`DriveConfig` per axis.

Each axis's ``emulation`` table says what to emulate: ``plant = "main"`` / ``"lift"`` are the
paper's ram and lift (:mod:`drive_emulator.plant`, with the switches of ``main_drive_config``
and ``lift_drive_config``); ``"generic"`` is a screw axis built from the description alone:
its factor group (gear, lead, rated torque), its soft limits and the emulation table's mass,
motor and switches (on the 4 kW product unless the identity names another). The node-ID, the
product (its EDS) and the power-on position are the description's; an emulated drive's
factor group is its own mechanics, and the emulator refuses a description that says otherwise
(the master would refuse that drive too).

The broach (35.4 kg, P) is handed over between the lift and the ram (:class:`PayloadHandover`)
where the description's cycle has an ``engage`` and a ``retrieve`` step and both a ``main``
cutting axis and a ``lift`` axis: it rides on the lift until the ram's pulling head engages it
(both axes where they stand in the ``engage`` step), then on the ram until the lift's
retrieving head takes it back (both where they stand in ``retrieve``). Without a lift (the
main stroke alone) the broach stays in the pulling head: the ram carries it throughout.
"""

from __future__ import annotations

import math
from dataclasses import replace

from dbc.machine import AxisSpec, MachineDescription
from drive_emulator.config import (
    ENCODER_INCREMENTS_PER_REV,
    LIFT_PRODUCT_CODE,
    DriveConfig,
    lift_drive_config,
    main_drive_config,
)
from drive_emulator.errors import DriveConfigError
from drive_emulator.plant import (
    BROACH_KG,
    AxisParams,
    BroachParams,
    CuttingLoad,
    MotorParams,
    PayloadHandover,
    PlantVariation,
    WorkpieceParams,
)

SWITCH_INSIDE_STOP_M = 0.0015  # generic plant: limit switches this far inside the stop blocks
SOFT_INSIDE_LIMIT_M = 0.001  # generic plant: the drive's own limits inside the firmware's
GENERIC_MODE_RAD_S = 1500.0  # E: screw and end stops as stiff as the 10 kHz integration allows
GENERIC_DAMPING_RATIO = 0.05  # E
ENGAGE_STEP, RETRIEVE_STEP = "engage", "retrieve"
HANDOVER_TOLERANCE_M = 0.001  # E: both heads within 1 mm of where the cycle brings them


def workpiece(seed: int, material_factor: float = 1.0,
              tooth_scatter: float | None = None,
              engage_ramp_m: float | None = None) -> CuttingLoad:
    """The part the cutting axis broaches: the paper's broach, seeded per-tooth scatter.

    ``engage_ramp_m`` calibrates the length over which a tooth's force builds up (None: the
    default of :class:`BroachParams`, docs/plant.md gives its sensitivity).
    """
    part = WorkpieceParams(material_factor=material_factor)
    if tooth_scatter is not None:
        part = replace(part, tooth_scatter=tooth_scatter)
    broach = BroachParams()
    if engage_ramp_m is not None:
        broach = replace(broach, engage_ramp_m=engage_ramp_m)
    return CuttingLoad(broach, part, seed=seed)


def drive_configs(machine: MachineDescription, cutting: CuttingLoad | None = None,
                  plant: PlantVariation | None = None) -> tuple[DriveConfig, ...]:
    """One emulated drive per axis of ``machine``, in its order.

    Args:
        machine: the machine description.
        cutting: the cutting load of the cutting axis (None: a seed-1 workpiece).
        plant: scale factors on the cutting axis's plant (robustness runs).

    Raises:
        DriveConfigError: an axis cannot be emulated as described (named).
    """
    configs = []
    for axis in machine.axes:
        try:
            config = _drive_config(axis, cutting if cutting is not None else workpiece(1))
        except (DriveConfigError, ValueError) as exc:
            raise DriveConfigError(f"axis {axis.name}: {exc}") from exc
        if axis.cutting and plant is not None:
            config = replace(config, axis=plant.apply(config.axis))
        configs.append(config)
    return _with_broach_handover(machine, configs)


def positions_in_step(machine: MachineDescription, step: str) -> dict[str, float]:
    """Where each axis stands in ``step`` once its move there (if any) is done."""
    order = [spec.name for spec in machine.cycle.steps]
    index = order.index(step)
    positions = {}
    for axis in machine.axes:
        position_m = axis.park_m
        for move in axis.moves:
            if order.index(move.step) <= index:
                position_m = move.to_m
        positions[axis.name] = position_m
    return positions


def _with_broach_handover(machine: MachineDescription,
                          configs: list[DriveConfig]) -> tuple[DriveConfig, ...]:
    """The configs with the broach handed over between ram and lift (module docstring)."""
    steps = {spec.name for spec in machine.cycle.steps}
    ram = next((i for i, axis in enumerate(machine.axes)
                if axis.cutting and axis.emulation.plant == "main"), None)
    lift = next((i for i, axis in enumerate(machine.axes) if axis.emulation.plant == "lift"),
                None)
    if ram is None or lift is None or not {ENGAGE_STEP, RETRIEVE_STEP} <= steps:
        return tuple(configs)
    names = machine.axes[ram].name, machine.axes[lift].name
    engage = positions_in_step(machine, ENGAGE_STEP)
    retrieve = positions_in_step(machine, RETRIEVE_STEP)
    handover = PayloadHandover(BROACH_KG, (engage[names[0]], engage[names[1]]),
                               (retrieve[names[0]], retrieve[names[1]]),
                               tolerance_m=HANDOVER_TOLERANCE_M)
    for index, side in ((ram, handover.puller), (lift, handover.retriever)):
        axis = configs[index].axis
        configs[index] = replace(configs[index], axis=replace(
            axis, moving_mass_kg=axis.moving_mass_kg - BROACH_KG, payload=side))
    return tuple(configs)


def _drive_config(axis: AxisSpec, cutting: CuttingLoad) -> DriveConfig:
    emulation = axis.emulation
    start_m = axis.park_m if emulation.start_m is None else emulation.start_m
    if emulation.plant == "main":
        base = main_drive_config(cutting if axis.cutting else None, node_id=axis.node_id)
    elif emulation.plant == "lift":
        base = lift_drive_config(node_id=axis.node_id)
    else:
        base = _generic(axis, cutting if axis.cutting else None)
    _check_factor_group(axis, base)
    product = axis.identity.product_code
    return replace(base, start_position_m=start_m,
                   product_code=base.product_code if product is None else product)


def _check_factor_group(axis: AxisSpec, config: DriveConfig) -> None:
    scaling = axis.scaling
    ours = (ENCODER_INCREMENTS_PER_REV, 1, config.gear_motor_revs, 1, config.feed_um_per_rev, 1,
            config.rated_torque_mnm)
    described = (scaling.encoder_increments, scaling.encoder_motor_revs, scaling.gear_motor_revs,
                 scaling.gear_shaft_revs, scaling.feed_um, scaling.feed_shaft_revs,
                 scaling.rated_torque_mnm)
    if ours != described:
        raise DriveConfigError(
            f"the emulated {axis.emulation.plant} drive's factor group (encoder, gear, feed, "
            f"rated torque) is {ours}, the description's scaling {described}")


def _generic(axis: AxisSpec, cutting: CuttingLoad | None) -> DriveConfig:
    emulation, scaling = axis.emulation, axis.scaling
    rated_nm = scaling.rated_torque_nm
    max_speed = emulation.max_speed_rpm * math.pi / 30.0
    motor = MotorParams(rotor_inertia_kgm2=emulation.rotor_inertia_kgm2,
                        rated_torque_nm=rated_nm, peak_torque_nm=emulation.peak_torque_nm,
                        max_speed_rad_s=max_speed, corner_speed_rad_s=0.6 * max_speed,
                        torque_at_max_speed_nm=rated_nm,
                        brake_torque_nm=2.0 * emulation.peak_torque_nm)
    low, high = emulation.travel_m
    mass = emulation.moving_mass_kg
    stiffness_n_m = mass * GENERIC_MODE_RAD_S**2
    params = AxisParams(
        name=axis.name, motor=motor, gear_ratio=scaling.gear_ratio, lead_m=scaling.lead_m,
        motor_side_inertia_kgm2=emulation.rotor_inertia_kgm2, moving_mass_kg=mass,
        travel_min_m=low, travel_max_m=high, gravity_m_s2=9.81 if emulation.vertical else 0.0,
        stiffness_n_m=stiffness_n_m,
        damping_n_s_m=2.0 * GENERIC_DAMPING_RATIO * math.sqrt(stiffness_n_m * mass),
        coulomb_torque_nm=0.01 * rated_nm, static_torque_nm=0.015 * rated_nm,
        guide_normal_load_n=10.0 * mass, end_stop_stiffness_n_m=stiffness_n_m,
        end_stop_damping_n_s_m=2.0 * 0.2 * math.sqrt(stiffness_n_m * mass),
    )
    soft_low, soft_high = axis.soft_limits_m
    return DriveConfig(
        node_id=axis.node_id, axis=params,
        product_code=axis.identity.product_code or LIFT_PRODUCT_CODE,
        rated_torque_mnm=scaling.rated_torque_mnm,
        max_torque_permille=round(emulation.peak_torque_nm / rated_nm * 1000),
        gear_motor_revs=scaling.gear_motor_revs, feed_um_per_rev=scaling.feed_um,
        cutting=cutting, start_position_m=axis.park_m,
        software_limits_m=(soft_low + SOFT_INSIDE_LIMIT_M, soft_high - SOFT_INSIDE_LIMIT_M),
        negative_limit_switch_m=low + SWITCH_INSIDE_STOP_M,
        positive_limit_switch_m=high - SWITCH_INSIDE_STOP_M,
        home_switch_m=emulation.home_switch_m,
        home_switch_active_above=emulation.home_switch_active_above,
        following_error_window_m=axis.following_error_limit_m,
        quick_stop_deceleration_m_s2=axis.quick_stop_deceleration_m_s2,
        max_motor_speed_rpm=round(emulation.max_speed_rpm),
    )
