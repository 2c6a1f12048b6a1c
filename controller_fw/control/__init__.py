"""Position controllers of the main axis and the registry that builds them by name.

``make_controller("pid", PidParams(...))`` or ``ControllerConfig(type="pid").make()``; the
configuration file's ``[controller]`` table is a :class:`ControllerConfig`.

``"asmpid-paper"`` is the paper's plain law, eqs. (11)-(20) with nothing added
(:meth:`AsmpidParams.paper`: sgn(s), one γ, no dead zone, no bounds, no leakage, raw ds/dt, no
anti-windup). It is selectable for what it shows, not one of the laws compared by default
(:data:`COMPARED_NAMES`): on the machine model it does not stay stable (docs/asmpid-paper.md).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from controller_fw.config_tables import build_dataclass
from controller_fw.control.asmpid import Asmpid, AsmpidPaper, AsmpidParams
from controller_fw.control.base import ControlOutput, PositionController, Setpoint
from controller_fw.control.cascade import Cascade, CascadeParams
from controller_fw.control.pid import Pid, PidParams
from controller_fw.errors import ConfigError

ControllerParams = AsmpidParams | PidParams | CascadeParams


def _paper_params() -> AsmpidParams:
    return AsmpidParams.paper()


_REGISTRY: dict[str, tuple[type[Any], Callable[[Any], PositionController]]] = {
    "asmpid": (AsmpidParams, Asmpid),
    "pid": (PidParams, Pid),
    "cascade": (CascadeParams, Cascade),
    "asmpid-paper": (AsmpidParams, AsmpidPaper),
}
_DEFAULTS: dict[str, Callable[[], Any]] = {"asmpid-paper": _paper_params}
"""Default parameters of a controller that are not its parameter class's defaults."""

CONTROLLER_NAMES: tuple[str, ...] = tuple(_REGISTRY)
"""Valid controller names, the default first."""

COMPARED_NAMES: tuple[str, ...] = ("asmpid", "pid", "cascade")
"""The laws ``broach compare`` and ``broach study`` compare by default (not the paper's plain
law, which is selectable by name)."""


def field_name(name: str) -> str:
    """The :class:`ControllerConfig` field (and configuration table) of controller ``name``:
    ``"asmpid-paper"`` is ``asmpid_paper``, the others their own name."""
    return name.replace("-", "_")


def default_params(name: str) -> ControllerParams:
    """The default parameters of controller ``name`` (the paper's plain law for
    ``"asmpid-paper"``)."""
    _check_name(name, "controller type")
    params_type = _REGISTRY[name][0]
    params: ControllerParams = _DEFAULTS.get(name, params_type)()
    return params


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
        name: ``"asmpid"``, ``"pid"``, ``"cascade"`` or ``"asmpid-paper"``.
        params_section: its parameter dataclass, a mapping of its fields (a TOML table,
            checked like the configuration file, over the defaults), or None for the
            defaults.

    Raises:
        ConfigError: unknown name, parameters of another controller, or a bad mapping.
    """
    _check_name(name, "controller type")
    params_type, factory = _REGISTRY[name]
    if params_section is None:
        params: Any = default_params(name)
    elif isinstance(params_section, Mapping):
        params = build_dataclass(params_type, params_section,
                                 f"controller.{field_name(name)}", default_params(name))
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
        type: the controller that runs: ``"asmpid"``, ``"pid"``, ``"cascade"`` or
            ``"asmpid-paper"`` (the paper's plain law, parameters in ``asmpid_paper``).
        asmpid: ASMPID parameters (controller_fw.control.asmpid).
        pid: fixed-gain PID parameters (controller_fw.control.pid).
        cascade: position-P / velocity-PI cascade parameters (controller_fw.control.cascade).
        asmpid_paper: parameters of ``"asmpid-paper"``: by default the paper's plain law,
            eqs. (11)-(20) with every practical option off (``AsmpidParams.paper()``).
    """

    type: str = "asmpid"
    asmpid: AsmpidParams = field(default_factory=AsmpidParams)
    pid: PidParams = field(default_factory=PidParams)
    cascade: CascadeParams = field(default_factory=CascadeParams)
    asmpid_paper: AsmpidParams = field(default_factory=_paper_params)

    def __post_init__(self) -> None:
        _check_name(self.type, "controller.type")

    def params(self) -> ControllerParams:
        """The parameters of the selected controller."""
        selected: ControllerParams = getattr(self, field_name(self.type))
        return selected

    def make(self) -> PositionController:
        """A fresh instance of the selected controller."""
        return make_controller(self.type, self.params())


__all__ = [
    "COMPARED_NAMES",
    "CONTROLLER_NAMES",
    "Asmpid",
    "AsmpidPaper",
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
    "default_params",
    "field_name",
    "make_controller",
]
