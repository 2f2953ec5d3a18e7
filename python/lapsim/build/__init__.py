"""Modelica to FMU: flatten (pymoca), causalize, generate and compile (casadi), package.

The names that locate the sources and the FMUs and check that an FMU is current come from
:mod:`lapsim.build._sources` and need no compiler toolchain. The compiler itself (pymoca and
casadi, the ``build`` extra: ``pip install -e '.[build]'``) is imported only when one of its
names is first used, so that running FMUs never needs it.
"""

import importlib

from lapsim.errors import BuildError

from ._sources import (
    DEFAULT_MODEL,
    EXTENDED_MODEL,
    FMI_VERSIONS,
    FMU_DIR,
    HASH_MEMBER,
    LIBRARY_NAME,
    MODELICA_DIR,
    VARIANTS,
    default_fmu_path,
    fmu_identifier,
    fmu_source_hash,
    source_files,
    source_hash,
)

# name -> private module that defines it; these need pymoca and casadi.
_COMPILER = {
    "FlatModel": "_modelica",
    "FlatVariable": "_modelica",
    "flatten": "_modelica",
    "causalize": "_causalize",
    "build_fmu": "_fmu_build",
    "build_fmus": "_fmu_build",
    "generation_date": "_fmu_build",
    "main_build": "_fmu_build",
}


def __getattr__(name):
    if name in _COMPILER:
        try:
            module = importlib.import_module(f"{__name__}.{_COMPILER[name]}")
        except ImportError as error:
            raise BuildError(f"building FMUs needs the build extra ({error.name} is not installed): "
                             "pip install -e '.[build]'") from None
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DEFAULT_MODEL",
    "EXTENDED_MODEL",
    "FMI_VERSIONS",
    "FMU_DIR",
    "FlatModel",
    "FlatVariable",
    "HASH_MEMBER",
    "LIBRARY_NAME",
    "MODELICA_DIR",
    "VARIANTS",
    "build_fmu",
    "build_fmus",
    "generation_date",
    "causalize",
    "default_fmu_path",
    "flatten",
    "fmu_identifier",
    "fmu_source_hash",
    "main_build",
    "source_files",
    "source_hash",
]
