"""Exceptions of the bus contract package."""

__all__ = ["CodecError", "ContractError"]


class ContractError(ValueError):
    """Root of every error raised by the `dbc` package.

    Derives from ValueError, so callers that only know the standard library can
    still catch bad contract input.
    """


class CodecError(ContractError):
    """A frame could not be encoded or decoded."""
