"""Stable time step, mass scaling and their report (NumPy only)."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class TimeStepReport:
    """What sets the time step.

    dt : s, the step used; dt_stable : s, safety x the smallest element (or spring) limit before
    mass scaling; controlling : which element or spring sets it (the one holding most strain
    energy in the model's highest mode, or a spring whose own limit is lower); length : mm and
    wave_speed : mm/s of that element (NaN for a spring). Where mass scaling to a factor above 1
    follows, dt_stable and the controlling element come from the looser estimate that sets its
    target (``tiknee.solver.model.TARGET_ESTIMATE_TOL``). mass : tonne per part; added_mass :
    tonne per part from mass scaling (zero without it), and per rigid body given mass as a
    contact master (key "body 'name' (contact)"); scaled_elements : count per part.
    """

    dt: float
    dt_stable: float
    safety: float
    controlling: str
    length: float
    wave_speed: float
    mass: dict[str, float] = field(default_factory=dict)
    added_mass: dict[str, float] = field(default_factory=dict)
    scaled_elements: dict[str, int] = field(default_factory=dict)

    def summary(self) -> str:
        elem = (f": length {self.length:.4g} mm, wave speed {self.wave_speed:.4g} mm/s" if np.isfinite(self.length)
                else "")
        lines = [f"time step {self.dt:.4g} s (stable {self.dt_stable:.4g} s at safety {self.safety}, "
                 f"set by {self.controlling}{elem})"]
        for part, m in self.mass.items():
            add = self.added_mass.get(part, 0.0)
            lines.append(f"  part '{part}': mass {m:.4g} t, added by mass scaling {add:.4g} t "
                         f"({100 * add / m if m else 0:.3g} %), {self.scaled_elements.get(part, 0)} elements scaled")
        for what, add in self.added_mass.items():  # mass given to rigid contact masters (Model._contact_body_mass)
            if what not in self.mass:
                lines.append(f"  {what}: added {add:.4g} t")
        return "\n".join(lines)


ESTIMATE_TOL = 1e-4
"""ARPACK's tolerance for the largest frequency that sets a time step (:func:`max_frequency`)."""


def element_time_steps(length: np.ndarray, p_wave_modulus: float, density: float) -> tuple[np.ndarray, float]:
    """Per-element critical steps L / c with c = sqrt(M / rho) the dilatational wave speed (mm/s)."""
    c = float(np.sqrt(p_wave_modulus / density))
    return length / c, c


def density_scale_to(dt_elem: np.ndarray, safety: float, dt_target: float) -> np.ndarray:
    """Per-element density factors that raise safety * dt_e to dt_target where it is below (>= 1)."""
    return np.maximum(1.0, (dt_target / (safety * dt_elem)) ** 2)


def max_frequency(apply_k, mass: np.ndarray, free: np.ndarray, scale: float, *, tol: float = ESTIMATE_TOL,
                  start: np.ndarray | None = None, seed: int = 0) -> tuple[float, np.ndarray]:
    """Largest circular frequency (rad/s) of the lumped-mass system, and its mode shape.

    The top eigenpair of M^-1/2 K M^-1/2 on the free DOFs by Lanczos (ARPACK through
    ``scipy.sparse.linalg.eigsh``), with K x taken from the model's own internal-force kernel,
    linearised about its state by a displacement of size ``scale`` (mm). ``start`` (n, 3), a
    displacement such as a previous estimate's mode, starts the iteration (a seeded random vector
    otherwise: the result repeats bitwise). Returns omega_max and the mode (n, 3) as a displacement.

    Accuracy: ARPACK stops when the Ritz pair's residual is below ``tol`` times the Ritz value,
    which bounds the eigenvalue's error by the same fraction (1e-4 of omega^2: 5e-5 of omega, far
    inside the time step's safety factor); a Ritz value of a symmetric operator never exceeds its
    top eigenvalue. The operator is piecewise linear where a spring is tension-only or a contact
    opens, and the difference K x is one-sided: the mode's Rayleigh quotient is also taken with
    the opposite sign, and the larger of the three values is returned. Where ARPACK does not
    converge, the power iteration (:func:`power_iteration`) answers instead; where the forces
    are not finite (a state that has blown up), omega is NaN.
    """
    from scipy.sparse.linalg import ArpackError, LinearOperator, eigsh

    mass3 = np.repeat(np.asarray(mass, float)[:, None], 3, axis=1)
    # flat indices (C order) of the active DOFs
    active = np.flatnonzero(((mass3 > 0) & (np.asarray(free) != 0)).ravel())
    n_act = active.size
    if n_act == 0:
        return 0.0, np.zeros(mass3.shape)
    w = 1.0 / np.sqrt(mass3.ravel()[active])

    def shape(x):  # a vector of the active DOFs as a displacement (n, 3)
        u = np.zeros(mass3.size)
        u[active] = w * x
        return u.reshape(mass3.shape)

    def matvec(x):
        u = shape(np.ravel(x))
        eps = scale / max(np.abs(u).max(), 1e-300)
        y = w * apply_k(eps * u).ravel()[active] / eps
        if not np.isfinite(y).all():
            raise _NotFinite
        return y

    with one_blas_thread():
        try:
            if n_act <= 3:  # too small for ARPACK: the dense operator
                A = np.column_stack([matvec(e) for e in np.eye(n_act)])
                lam, vec = np.linalg.eigh(0.5 * (A + A.T))
                x = vec[:, -1]
            else:
                if start is not None and np.any(np.asarray(start, float).ravel()[active]):
                    v0 = np.asarray(start, float).ravel()[active] / w
                else:
                    v0 = np.random.default_rng(seed).standard_normal(n_act)
                try:
                    lam, vec = eigsh(LinearOperator((n_act, n_act), matvec=matvec, dtype=float), k=1, which="LA",
                                     tol=tol, v0=v0, maxiter=50)
                except ArpackError:  # no convergence, or no Krylov space to build
                    return power_iteration(apply_k, mass, free, scale, seed=seed)
                x = vec[:, 0]
            x = x / np.linalg.norm(x)
            rq = max(float(lam[-1]), float(x @ matvec(x)), float(x @ -matvec(-x)))
        except _NotFinite:  # a state that has blown up: no frequency (the divergence checks report it)
            return float("nan"), np.zeros(mass3.shape)
        return float(np.sqrt(max(rq, 0.0))), shape(x)


@contextmanager
def one_blas_thread():
    """Every BLAS library loaded (OpenBLAS, MKL, ...) on one thread inside the block, and on its
    own count again after it (threadpoolctl; a library it cannot detect is left as it is).

    The estimates interleave the force kernels, on Taichi's threads, with BLAS calls (ARPACK's
    orthogonalisation, the norms). A multithreaded BLAS leaves its threads spinning after each
    call, on the cores that Taichi's threads need next, which slows the force products. And the
    threads split BLAS's reductions, so their number changes the estimate's round-off, and with
    it the time step: on one thread the step does not depend on BLAS's thread count, which is
    the machine's core count by default. The figures are in docs/benchmarks.md.
    """
    import scipy.sparse.linalg  # noqa: F401  (loads ARPACK's BLAS before the limit is set)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


class _NotFinite(Exception):
    pass


def power_iteration(apply_k, mass: np.ndarray, free: np.ndarray, scale: float, iterations: int = 300,
                    rtol: float = 1e-6, seed: int = 0, min_iterations: int = 50) -> tuple[float, np.ndarray]:
    """Largest circular frequency (rad/s) of the lumped-mass system by power iteration.

    Iterates x <- M^-1/2 K M^-1/2 x on the free DOFs, with K x as in :func:`max_frequency`.
    Returns omega_max = sqrt(Rayleigh quotient) and the mode shape (n, 3) as a displacement. At
    least ``min_iterations`` are taken, since a slowly rising quotient can look settled early. The
    Rayleigh quotient approaches the top eigenvalue from below, and slowly where the top of the
    spectrum is dense (the knee: 150-280 products to settle to 1e-6): :func:`max_frequency`'s
    fallback and its reference in the tests.
    """
    rng = np.random.default_rng(seed)
    w = 1.0 / np.sqrt(np.where(mass > 0, mass, np.inf))[:, None] * free
    x = rng.standard_normal(mass.shape + (3,)) * free
    rq_old = 0.0
    with one_blas_thread():
        for it in range(iterations):
            x /= np.linalg.norm(x)
            u = w * x
            eps = scale / max(np.abs(u).max(), 1e-300)
            y = w * apply_k(eps * u) / eps
            rq = float(np.sum(x * y))
            x = y
            if it >= min_iterations and abs(rq - rq_old) <= rtol * abs(rq):
                break
            rq_old = rq
        return float(np.sqrt(max(rq, 0.0))), w * x / np.linalg.norm(x)
