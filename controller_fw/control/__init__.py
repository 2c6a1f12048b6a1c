"""Position controllers of the main axis and the registry that builds them by name.

``make_controller("pid", PidParams(...))`` or ``ControllerConfig(type="pid").make()``; the
configuration file's ``[controller]`` table is a :class:`ControllerConfig`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from controller_fw.control.asmpid import Asmpid, AsmpidParams
from controller_fw.control.base import ControlOutput, PositionController, Setpoint
from controller_fw.control.cascade import Cascade, CascadeParams
from controller_fw.control.pid import Pid, PidParams
from controller_fw.errors import ConfigError

ControllerParams = AsmpidParams | PidParams | CascadeParams

_REGISTRY: dict[str, tuple[type[Any], Callable[[Any], PositionController]]] = {
    "asmpid": (AsmpidParams, Asmpid),
    "pid": (PidParams, Pid),
    "cascade": (CascadeParams, Cascade),
}
CONTROLLER_NAMES: tuple[str, ...] = tuple(_REGISTRY)
"""Valid controller names, the default first."""


def _check_name(name: str, key: str) -> None:
    if name not in _REGISTRY:
        raise ConfigError(
            f"{key} must be one of {', '.join(CONTROLLER_NAMES)}, got {name!r}"
        )


def make_controller(
    name: str, params_section: ControllerParams | Mapping[str, Any] | None = None
) -> PositionController:
    """Build the controller called ``name``.

    Args:
        name: ``"asmpid"``, ``"pid"`` or ``"cascade"``.
        params_section: its parameter dataclass, a mapping of its fields (a TOML table,
            checked like the configuration file), or None for the defaults.

    Raises:
        ConfigError: unknown name, parameters of another controller, or a bad mapping.
    """
    _check_name(name, "controller type")
    params_type, factory = _REGISTRY[name]
    if params_section is None:
        params: Any = params_type()
    elif isinstance(params_section, Mapping):
        from controller_fw.config_file import build_dataclass  # here: it imports config

        params = build_dataclass(params_type, params_section, f"controller.{name}")
    elif isinstance(params_section, params_type):
        params = params_section
    else:
        raise ConfigError(
            f"controller {name!r} takes {params_type.__name__}, "
            f"got {type(params_section).__name__}"
        )
    return factory(params)


@dataclass(frozen=True)
class ControllerConfig:
    """The main axis's position controller: which one runs and the parameters of each.

    Attributes:
        type: the controller that runs: ``"asmpid"``, ``"pid"`` or ``"cascade"``.
        asmpid: ASMPID parameters (controller_fw.control.asmpid).
        pid: fixed-gain PID parameters (controller_fw.control.pid).
        cascade: position-P / velocity-PI cascade parameters (controller_fw.control.cascade).
    """

    type: str = "asmpid"
    asmpid: AsmpidParams = field(default_factory=AsmpidParams)
    pid: PidParams = field(default_factory=PidParams)
    cascade: CascadeParams = field(default_factory=CascadeParams)

    def __post_init__(self) -> None:
        _check_name(self.type, "controller.type")

    def params(self) -> ControllerParams:
        """The parameters of the selected controller."""
        selected: ControllerParams = getattr(self, self.type)
        return selected

    def make(self) -> PositionController:
        """A fresh instance of the selected controller."""
        return make_controller(self.type, self.params())


__all__ = [
    "CONTROLLER_NAMES",
    "Asmpid",
    "AsmpidParams",
    "Cascade",
    "CascadeParams",
    "ControlOutput",
    "ControllerConfig",
    "ControllerParams",
    "Pid",
    "PidParams",
    "PositionController",
    "Setpoint",
    "make_controller",
]
