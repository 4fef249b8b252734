"""Run files: the HDF5 writer used by the solver driver and the Taichi-free reader (h5py + numpy only).

See :mod:`tiknee.io.runfile` for the file layout.
"""

from tiknee.io.runfile import (
    KINEMATICS_NAMES,
    SCHEMA,
    STATE_ATTRS,
    UNITS,
    RunFile,
    RunFileError,
    RunFileWriteError,
    RunWriter,
    ScenarioMismatchError,
    check_resume,
)

__all__ = [
    "KINEMATICS_NAMES",
    "SCHEMA",
    "STATE_ATTRS",
    "UNITS",
    "RunFile",
    "RunFileError",
    "RunFileWriteError",
    "RunWriter",
    "ScenarioMismatchError",
    "check_resume",
]
