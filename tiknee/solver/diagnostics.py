"""The solver's error messages: where a node sits in the model, what blew up, what did not settle."""

from __future__ import annotations

import numpy as np


def where_node(model, n: int) -> str:
    """Node n with the parts, rigid body and springs it belongs to."""
    what = [f"part '{p}'" for p in model.mesh.blocks if np.any(model.mesh.blocks[p].conn == n)]
    b = int(model.node_body_np[n])
    if b >= 0:
        how = "slid on" if np.isin(n, model.bodies.slid_nodes) else "slaved to"
        what.append(f"{how} body '{model.body_names[b]}'")
    sp = model.springs
    if sp.n:
        hit = np.flatnonzero((sp.node_a == n) | (sp.node_b == n))
        what += [f"springs '{name}'" for name, (a, e) in sp.ranges.items() if np.any((hit >= a) & (hit < e))]
    return f"node {n} ({', '.join(what) or 'no element'})"


def culprit(model, state) -> str:
    """The fastest node and the element holding the most strain energy, for divergence messages."""
    v = state.node_v.to_numpy()
    speed = np.sqrt(np.sum(v * v, axis=1))
    speed = np.where(np.isfinite(speed), speed, np.inf)
    out = [f"fastest {where_node(model, int(np.argmax(speed)))} at {float(speed.max(initial=0.0)):.4g} mm/s"]
    best = None
    for i, g in enumerate(model.groups):
        w = g.energies(state.node_u, state.scratch[i], state.params[i])
        w = np.where(np.isfinite(w), w, np.inf)
        if w.size and (best is None or w.max() > best[2]):
            best = (g.part, int(np.argmax(w)), float(w.max()))
    if best is not None:
        out.append(f"most strain energy in part '{best[0]}' element {best[1]} ({best[2]:.4g} mJ)")
    return "; ".join(out)


def not_converged(model, step, measures: tuple[float, float, float], host: dict, slid_r2: np.ndarray,
                  n_kept: int) -> str:
    """The message of a step that ran out of increments: its residuals against the tolerances, and
    the nodes with the largest residual and displacement (``slid_r2``: the slid nodes' squared
    residuals along their own axes)."""
    residual, m_res, disp_change = measures
    r = host["residual"] * model.node_free_np * (model.node_body_np == -1)[:, None]  # own free DOFs
    r2 = np.sum(r * r, axis=1)
    r2[model.bodies.slid_nodes] = slid_r2
    u2 = np.sum(host["u"] * host["u"], axis=1)
    return (f"step '{step.name}' did not converge in {step.max_steps} increments: residual {residual:.3g} "
            f"(moment {m_res:.3g}, tolerance {step.tol_force:.3g}), displacement change {disp_change:.3g} "
            f"(tolerance {step.tol_disp:.3g}); largest nodal residual {np.sqrt(r2.max(initial=0.0)):.4g} N at "
            f"{where_node(model, int(np.argmax(r2)))}, largest displacement {np.sqrt(u2.max(initial=0.0)):.4g} mm at "
            f"{where_node(model, int(np.argmax(u2)))} (a displacement that keeps growing is a mechanism: a part or "
            f"body without enough supports); {n_kept} converged steps are kept.")
