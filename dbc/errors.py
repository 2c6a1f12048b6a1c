"""Exceptions of the bus contract package."""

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
