"""The deformed knee, rendered off screen (pyvista), coloured by contact pressure.

Every part's outer surface in a state's deformed configuration (the run file's displacements,
magnified by ``scale`` if asked), coloured by the nodal contact pressure summed over the contact
passes (:data:`tiknee.io.vtk_export.POINT_FIELDS`); the femoral side (the femur and its
cartilage) is drawn translucent so that the tibial plateau and the menisci, where the pressure
is, show through it. The camera looks from anterior, above the joint line. No Taichi.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from tiknee.io import RunFile
from tiknee.io.vtk_export import POINT_FIELDS
from tiknee.post.maps import moment_title, off_screen

VTK_CELL = {"hexahedron": 12, "tetra": 10}
"""VTK cell type ids of the volume cells."""

TRANSLUCENT = ("femur", "femoral_cartilage")
"""Parts drawn see-through (opacity 0.18): they hide the tibial contact from any outside view."""


def render_knee(run: RunFile | str | Path, state: int, out_png: str | Path, *, scale: float = 1.0,
                window: tuple[int, int] = (1000, 800)) -> Path:
    """Render state ``state`` of a knee run file into ``out_png``; returns the path."""
    import pyvista as pv

    own = not isinstance(run, RunFile)
    rf = RunFile(run) if own else run
    try:
        s = rf.state(state)
        x = rf.nodes + scale * np.asarray(s["u"], float)
        pressure = POINT_FIELDS["contact_pressure"](rf, s)
        attrs = rf.model_attrs
        title = moment_title(float(s["moment_Nm"])) if "moment_Nm" in s else str(s.get("name", state))
        parts = dict(rf.parts)
    finally:
        if own:
            rf.close()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    with off_screen("render_knee", out):
        plotter = pv.Plotter(off_screen=True, window_size=list(window))
        try:
            vmax = max(float(pressure.max()), 1e-12)
            first = next(iter(parts))
            for name, (kind, cells) in parts.items():
                cells = np.asarray(cells, dtype=np.int64)
                grid = pv.UnstructuredGrid(np.hstack([np.full((len(cells), 1), cells.shape[1]), cells]).ravel(),
                                           np.full(len(cells), VTK_CELL[kind], dtype=np.uint8), x)
                grid.point_data["contact pressure (MPa)"] = pressure
                with warnings.catch_warnings():  # newer pyvista asks for an algorithm= that older ones lack
                    warnings.simplefilter("ignore")
                    surface = grid.extract_surface()
                see_through = name in TRANSLUCENT
                # no contact (below 0.5 % of the peak) in grey, so the loaded areas stand out
                plotter.add_mesh(surface, scalars="contact pressure (MPa)", cmap="jet", clim=(0.005 * vmax, vmax),
                                 below_color="lightgrey", opacity=0.18 if see_through else 1.0,
                                 show_scalar_bar=name == first, scalar_bar_args={
                                     "title": "contact pressure (MPa)", "vertical": True, "position_x": 0.85,
                                     "position_y": 0.25, "height": 0.5, "below_label": "none"})
            centre = np.asarray(attrs.get("knee_centre", x.mean(axis=0)), float)
            anterior = np.asarray(attrs.get("anterior_axis", (0.0, 1.0, 0.0)), float)
            proximal = np.asarray(attrs.get("proximal_axis", (0.0, 0.0, 1.0)), float)
            size = float(np.ptp(x, axis=0).max())
            plotter.camera_position = [tuple(centre + size * (1.1 * anterior + 0.6 * proximal)), tuple(centre),
                                       tuple(proximal)]
            plotter.add_text(f"{title}, deformed" + (f" x{scale:g}" if scale != 1.0 else ""), font_size=14)
            plotter.screenshot(str(out))
        finally:
            plotter.close()
    return out
