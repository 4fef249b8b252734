"""Given measured data, show what the simulation gets wrong, name the cause, extend the model
and measure the gain (``tiknee diagnose``; docs/diagnosis.md).

The measured-data reader (:mod:`.measured`) and the noise model (:mod:`.noise`); residuals,
the consistency test and the named features (:mod:`.features`); the virtual K-scan sensor
(:mod:`.sensor`); the catalogue of mechanisms (:mod:`.mechanisms`), their fits and held-out
scores (:mod:`.fit`), the decision (:mod:`.engine`) over sweeps cached and run as jobs
(:mod:`.evaluate`); the whole run and its report (:mod:`.pipeline`, :mod:`.report`); synthetic
data with a hidden effect for the tests (:mod:`.synthetic`).
"""

from .measured import CURVES, MeasuredData, MeasuredDataError, parse_measured, read_measured
from .noise import NoiseModel

__all__ = ["CURVES", "MeasuredData", "MeasuredDataError", "NoiseModel", "parse_measured", "read_measured"]
