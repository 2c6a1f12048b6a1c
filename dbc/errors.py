"""Exceptions of the bus contract package, and their tree::

    ContractError, ValueError   root of every error raised by the `dbc` package
     ├── CodecError             a frame could not be encoded or decoded
     └── DescriptionError       a machine description is missing a key, wrong or inconsistent
"""

__all__ = ["CodecError", "ContractError", "DescriptionError"]


class ContractError(ValueError):
    """Root of every error raised by the `dbc` package.

    Derives from ValueError, so callers that only know the standard library can
    still catch bad contract input.
    """


class CodecError(ContractError):
    """A frame could not be encoded or decoded."""


class DescriptionError(ContractError):
    """A machine description is missing a key, has a wrong type or value, or is inconsistent."""
