"""Independent reference solutions that the Taichi solver is verified against.

Nothing here imports Taichi or shares code with :mod:`tiknee.solver`: the point of this
package is to be a second, separately written implementation (plain NumPy/SciPy).
"""
