"""The optional compiled build: ``BROACH_COMPILE=1`` at install compiles the lockstep hot path
with mypyc (``[tool.broach] compiled-modules`` in pyproject.toml); without it, pure Python.

    pip install 'setuptools>=77' wheel
    BROACH_COMPILE=1 pip install --no-build-isolation -e '.[dev]'

``--no-build-isolation`` builds with the mypy of the environment (the ``dev`` extra's), the
one that type-checks the code. Everything else is in pyproject.toml.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import setuptools
from setuptools import setup

COMPILE_ENV = "BROACH_COMPILE"
MIN_SETUPTOOLS = 77  # pyproject.toml's build requirement (its license field)


def compiled_modules() -> list[str]:
    """The source files the compiled build compiles."""
    with (Path(__file__).parent / "pyproject.toml").open("rb") as file:
        modules: list[str] = tomllib.load(file)["tool"]["broach"]["compiled-modules"]
    return modules


def ext_modules() -> list[object]:
    """mypyc's extensions when ``BROACH_COMPILE=1``, none otherwise."""
    flag = os.environ.get(COMPILE_ENV, "0")
    if flag not in ("0", "1"):
        raise SystemExit(f"{COMPILE_ENV} must be 0 or 1, got {flag!r}")
    if flag == "0":
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        raise SystemExit(f"{COMPILE_ENV}=1 needs mypy in the build environment: install the "
                         "dev extra first and pass --no-build-isolation") from None
    if int(setuptools.__version__.split(".")[0]) < MIN_SETUPTOOLS:
        raise SystemExit(f"{COMPILE_ENV}=1 builds without isolation, with this environment's "
                         f"setuptools {setuptools.__version__}: it needs {MIN_SETUPTOOLS} or "
                         f"later (pip install 'setuptools>={MIN_SETUPTOOLS}' wheel)")
    # NATIVE is dbc/rounding.py's switch: always true when compiled (its docstring says why)
    return list(mypycify(["--always-true", "NATIVE", *compiled_modules()], opt_level="3"))


setup(ext_modules=ext_modules())
