"""The EDS of each emulated drive product: the identity in it is what the drive answers.

The BROACH-SD servo drives share one object dictionary; each product has its own EDS with its
identity (ProductNumber = 0x1018:2), its name (0x1008) and its motor defaults (rated torque
0x6076, max torque 0x6072). ``dbc/eds/broach_sd14.eds`` is kept by hand; the other products'
files are written from it by ``python -m dbc`` (:func:`render_eds`) and a test keeps them equal.
Every value a drive answers at power-on that is not in its EDS is commissioning for its axis
(factor group, limits), as the drive's own power-on values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Final

from dbc.errors import ContractError

__all__ = ["EDS_DIR", "PRODUCTS", "Product", "eds_path", "product", "render_dcf", "render_eds"]

EDS_DIR: Final = Path(__file__).with_name("eds")


@dataclass(frozen=True)
class Product:
    """One drive product.

    Attributes:
        code: its product code, 0x1018:2.
        file: its EDS file name in ``dbc/eds``.
        name: its product name ([DeviceInfo] ProductName, 0x1008).
        order_code: [DeviceInfo] OrderCode.
        rated_torque_mnm: 0x6076 of its motor, mN·m.
        max_torque_permille: 0x6072 default, per-mille of the rated torque.
    """

    code: int
    file: str
    name: str
    order_code: str
    rated_torque_mnm: int
    max_torque_permille: int

    @property
    def path(self) -> Path:
        """Its EDS file."""
        return EDS_DIR / self.file

    def overrides(self) -> dict[tuple[str, str], str]:
        """The (section, key) values of its EDS that differ between products."""
        return {
            ("FileInfo", "FileName"): self.file,
            ("FileInfo", "Description"): f"{self.name} (emulated CiA 402 servo drive of the "
                                         "servo broaching machine)",
            ("DeviceInfo", "ProductName"): self.name,
            ("DeviceInfo", "ProductNumber"): f"0x{self.code:08X}",
            ("DeviceInfo", "OrderCode"): self.order_code,
            ("1008", "DefaultValue"): self.name,
            ("1018sub2", "DefaultValue"): f"0x{self.code:08X}",
            ("6076", "DefaultValue"): str(self.rated_torque_mnm),
            ("6072", "DefaultValue"): str(self.max_torque_permille),
        }


PRODUCTS: Final = (
    Product(0x0014_0001, "broach_sd14.eds", "BROACH-SD14 servo drive", "BROACH-SD14",
            75_000, 2867),  # 14 kW, 75 N·m rated, 215 N·m peak
    Product(0x0004_0001, "broach_sd4.eds", "BROACH-SD4 servo drive", "BROACH-SD4",
            22_000, 2045),  # 4 kW, 22 N·m rated, 45 N·m peak
)
"""Every emulated product; the first one's EDS is the hand-kept source."""


def product(code: int) -> Product:
    """The product with ``code``.

    Raises:
        ContractError: no emulated product has it.
    """
    for candidate in PRODUCTS:
        if candidate.code == code:
            return candidate
    known = ", ".join(f"0x{p.code:08X} ({p.order_code})" for p in PRODUCTS)
    raise ContractError(f"no emulated drive product has product code 0x{code:08X}: {known}")


def eds_path(code: int) -> Path:
    """The EDS of the product with ``code``."""
    return product(code).path


def render_eds(source: str, target: Product) -> str:
    """The EDS of ``target``: ``source`` (another product's EDS) with ``target``'s values.

    Raises:
        ContractError: a value to replace is not in the source.
    """
    overrides = target.overrides()
    done: set[tuple[str, str]] = set()
    section = ""
    lines = []
    for line in source.splitlines():
        stripped = line.strip()
        if stripped.startswith("[") and stripped.endswith("]"):
            section = stripped[1:-1]
        key, sep, _ = line.partition("=")
        if sep and (section, key) in overrides:
            line = f"{key}={overrides[(section, key)]}"
            done.add((section, key))
        lines.append(line)
    missing = set(overrides) - done
    if missing:
        raise ContractError(f"the source EDS has no {sorted(missing)}")
    return "\n".join(lines) + "\n"


def render_dcf(eds: str, node_id: int, values: dict[tuple[int, int], int],
               bitrate_kbit_s: int = 1000) -> str:
    """A CiA 306 DCF of one node: the product's EDS text with its commissioning
    ([DeviceComissioning] node-ID and bit rate) and a ParameterValue for each of ``values``
    (by index and sub-index; a variable's sub-index is 0).

    Raises:
        ContractError: an object of ``values`` is not in the EDS.
    """
    wanted = {(f"{index:04X}" if sub == 0 else f"{index:04X}sub{sub:X}"): value
              for (index, sub), value in values.items()}
    lines: list[str] = []
    section, found = "", set()
    for line in eds.splitlines():
        stripped = line.strip()
        if stripped.startswith("[") and stripped.endswith("]"):
            section = stripped[1:-1]
        lines.append(line)
        if line.startswith("DefaultValue=") and section.upper() in {k.upper() for k in wanted}:
            key = next(k for k in wanted if k.upper() == section.upper())
            lines.append(f"ParameterValue=0x{wanted[key]:X}" if wanted[key] >= 0
                         else f"ParameterValue={wanted[key]}")
            found.add(key)
    missing = set(wanted) - found
    if missing:
        raise ContractError(f"the EDS has no object {sorted(missing)} for the DCF")
    commissioning = ["", "[DeviceComissioning]", f"NodeID={node_id}",
                     f"Baudrate={bitrate_kbit_s}", f"NodeName=node{node_id}"]
    return "\n".join(lines + commissioning) + "\n"
