"""tiknee: knee-joint contact mechanics with a Taichi explicit finite-element solver.

Units throughout are the Abaqus-style consistent set of :mod:`tiknee.conventions`
(mm, N, s, MPa, tonne/mm^3).
"""

__version__ = "0.1.0"
