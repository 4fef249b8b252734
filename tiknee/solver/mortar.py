"""Dual mortar weights of a tied interface (NumPy, set-up only).

For slave nodes s and master nodes a the tie is u_s = sum_a T_sa u_a with
T_sa = M_sa / D_s, D_s = int N_s dA and M_sa = int Phi_s N_a dA over the slave surface, Phi_s the
dual shape functions of the slave facets (biorthogonal to N: int Phi_s N_s' = delta D_s; Wohlmuth
2000, SIAM J. Numer. Anal. 38:989). The residual passes to the master with T^T. Because the Phi
of a facet sum to one, a uniform traction passes exactly (sum_s T_sa D_s = int N_a), and by
biorthogonality a linear field is reproduced (sum_a T_sa X_a = X_s on a flat interface): the tie
passes the patch test, which node-to-surface ties do not.

The integrals are exact on flat interfaces: each slave facet is cut by the master
facets (Sutherland-Hodgman clipping in the facet's plane), each piece is split into triangles and
integrated by a degree-5 rule (Phi_s N_a is at most of degree 4 on parallelogram facets). Both
sides keep their elements' own face functions (linear on triangles, bilinear on quads): with the
master split into triangles the corner nodes of a quad would get 1/3 or 1/6 of its area instead
of the 1/4 its element forces use, and the patch test would fail there. On curved interfaces the projection
onto each facet's plane makes them approximate.
"""

import numpy as np
from scipy.spatial import cKDTree

# 7-point degree-5 rule on the reference triangle (Dunavant 1985), barycentric points and weights
_A, _B = 0.059715871789770, 0.470142064105115
_C, _D = 0.797426985353087, 0.101286507323456
_BARY = np.array([[1 / 3, 1 / 3, 1 / 3], [_A, _B, _B], [_B, _A, _B], [_B, _B, _A],
                  [_C, _D, _D], [_D, _C, _D], [_D, _D, _C]])
_W = np.array([0.225, *[0.132394152788506] * 3, *[0.125939180544827] * 3])
_QUAD_CORNERS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)


def _frame(pts3: np.ndarray):
    c = pts3.mean(axis=0)
    n = np.cross(pts3[1] - pts3[0], pts3[2] - pts3[0])
    if len(pts3) == 4:
        n = np.cross(pts3[2] - pts3[0], pts3[3] - pts3[1])
    n /= np.linalg.norm(n)
    e1 = pts3[1] - pts3[0]
    e1 -= (e1 @ n) * n
    e1 /= np.linalg.norm(e1)
    return c, np.stack([e1, np.cross(n, e1)])


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _clip(poly: np.ndarray, clipper: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon (m, 2) inside a convex polygon (k, 2)."""
    if _cross2(clipper[1] - clipper[0], clipper[2] - clipper[0]) < 0:
        clipper = clipper[::-1]
    out = poly
    k = len(clipper)
    for i in range(k):
        a, b = clipper[i], clipper[(i + 1) % k]
        if len(out) == 0:
            break
        side = _cross2(b - a, out - a)  # >= 0 inside
        new = []
        for j in range(len(out)):
            p, q, sp, sq = out[j], out[(j + 1) % len(out)], side[j], side[(j + 1) % len(out)]
            if sp >= 0:
                new.append(p)
            if (sp >= 0) != (sq >= 0):
                new.append(p + (q - p) * (sp / (sp - sq)))
        out = np.array(new) if new else np.zeros((0, 2))
    return out


def _slave_shape(xy: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Slave facet shape functions at 2D points: linear on triangles, bilinear on quads (Newton inverse)."""
    if len(corners) == 3:
        T = np.column_stack([corners[1] - corners[0], corners[2] - corners[0]])
        lb = np.linalg.solve(T, (xy - corners[0]).T).T
        return np.column_stack([1 - lb.sum(axis=1), lb])
    xi = np.zeros((len(xy), 2))
    for _ in range(20):
        N = 0.25 * (1 + xi[:, None, 0] * _QUAD_CORNERS[:, 0]) * (1 + xi[:, None, 1] * _QUAD_CORNERS[:, 1])
        dN = np.stack([0.25 * _QUAD_CORNERS[:, 0] * (1 + xi[:, None, 1] * _QUAD_CORNERS[:, 1]),
                       0.25 * _QUAD_CORNERS[:, 1] * (1 + xi[:, None, 0] * _QUAD_CORNERS[:, 0])], axis=2)
        res = N @ corners - xy
        J = np.einsum("pai,ak->pki", dN, corners)
        step = np.linalg.solve(J, res[..., None])[..., 0]
        xi -= step
        if np.abs(step).max() < 1e-14:
            break
    return 0.25 * (1 + xi[:, None, 0] * _QUAD_CORNERS[:, 0]) * (1 + xi[:, None, 1] * _QUAD_CORNERS[:, 1])


def _facet_integrals(corners: np.ndarray):
    """int N_i N_j (k, k) and int N_i (k,) over one slave facet (2D corners), by the triangle rule."""
    pieces = [corners] if len(corners) == 3 else [corners[[0, 1, 2]], corners[[0, 2, 3]]]
    M = np.zeros((len(corners),) * 2)
    for tri in pieces:
        area = 0.5 * abs(_cross2(tri[1] - tri[0], tri[2] - tri[0]))
        N = _slave_shape(_BARY @ tri, corners)
        M += area * np.einsum("q,qi,qj->ij", _W, N, N)
    return M, M.sum(axis=1)


def mortar_weights(nodes: np.ndarray, slave_facets: np.ndarray, master_facets: np.ndarray):
    """Rows of T: slave node ids (n,), and for each a list of (master node id, weight) pairs.

    Raises ValueError naming a slave node that the master surface does not cover (its weights
    would not sum to one, and the tie could not reproduce a rigid motion).
    """
    tree = cKDTree(nodes[master_facets].mean(axis=1))
    m_size = np.linalg.norm(nodes[master_facets] - nodes[master_facets].mean(axis=1)[:, None], axis=2).max()
    Msa: dict[tuple[int, int], float] = {}
    D: dict[int, float] = {}
    for f in slave_facets:
        p3 = nodes[f]
        c, E = _frame(p3)
        corners = (p3 - c) @ E.T
        Mf, Df = _facet_integrals(corners)
        A = np.diag(Df) @ np.linalg.inv(Mf)  # Phi = A N (dual basis)
        for s, d in zip(f, Df):
            D[int(s)] = D.get(int(s), 0.0) + d
        radius = np.linalg.norm(p3 - c, axis=1).max() + m_size
        for t in tree.query_ball_point(c, radius):
            mt = master_facets[t]
            m2 = (nodes[mt] - c) @ E.T
            poly = _clip(corners, m2)
            if len(poly) < 3:
                continue
            for k in range(1, len(poly) - 1):
                sub = poly[[0, k, k + 1]]
                area = 0.5 * abs(_cross2(sub[1] - sub[0], sub[2] - sub[0]))
                if area <= 1e-14 * np.abs(corners).max() ** 2:
                    continue
                q = _BARY @ sub
                Phi = _slave_shape(q, corners) @ A.T  # (nq, k)
                Nm = _slave_shape(q, m2)  # master shape functions: linear or bilinear, as its elements
                contrib = area * np.einsum("q,qi,qj->ij", _W, Phi, Nm)
                for i, s in enumerate(f):
                    for j, a in enumerate(mt):
                        Msa[(int(s), int(a))] = Msa.get((int(s), int(a)), 0.0) + contrib[i, j]
    slaves = np.array(sorted(D))
    rows = {int(s): [] for s in slaves}
    for (s, a), m in Msa.items():
        if abs(m) > 1e-14 * D[s]:
            rows[s].append((a, m / D[s]))
    for s in slaves:
        total = sum(w for _, w in rows[int(s)])
        # 1e-2: the quadrature over clipped pieces is exact only for parallelogram slave quads (the
        # map to a general quad's coordinates is not affine); on distorted quads the sum is off by
        # up to a few 1e-4 and is normalised below. A partly uncovered support is off by far more.
        if abs(total - 1.0) > 1e-2:
            raise ValueError(f"mortar tie: slave node {int(s)} is covered by the master surface for only "
                             f"{100 * total:.4g} % of its support; the master must cover the slave surface")
        rows[int(s)] = sorted((a, w / total) for a, w in rows[int(s)])  # rigid motions exactly
    return slaves, [rows[int(s)] for s in slaves]
