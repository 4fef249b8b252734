"""Given measured data, show what the simulation gets wrong (:mod:`.features`, :mod:`.report`).

Built so far: the measured-data reader (:mod:`.measured`), the noise model (:mod:`.noise`), the
residuals, the consistency test and the named features with their uncertainties, and the report
(``tiknee diagnose``). Not built yet: the mechanism catalogue, its fits, the named cause, the
extended scenario and the gain.
"""

from .measured import CURVES, MeasuredData, MeasuredDataError, parse_measured, read_measured
from .noise import NoiseModel

__all__ = ["CURVES", "MeasuredData", "MeasuredDataError", "NoiseModel", "parse_measured", "read_measured"]
