"""Figure 10 of Mootanah et al. (2014): tibial contact pressure maps, rendered off screen (pyvista).

The tibial cartilage contact surfaces (the ``slave_surface`` of the tibial contact passes) are
viewed from above (proximal axis towards the camera, anterior up in the image) and coloured by the
nodal pressure summed over the tibial passes, one panel per state, one shared colour scale.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Sequence

import numpy as np

from tiknee.io import RunFile
from tiknee.post.compartments import nodal_tibial_load


def moment_title(moment_Nm: float) -> str:
    """A panel title such as "15 N m varus", "0 N m", "15 N m valgus"."""
    if moment_Nm > 0.0:
        return f"{moment_Nm:g} N m varus"
    if moment_Nm < 0.0:
        return f"{-moment_Nm:g} N m valgus"
    return "0 N m"


def _tibial_faces(run: RunFile) -> tuple[np.ndarray, np.ndarray]:
    """Flat pyvista face array ([k, i0, .., ik-1] per face) and sorted node ids of the tibial slave surfaces."""
    names = sorted({p["slave_surface"] for p in run.contact_passes.values() if p.get("tibial", False)})
    if not names:
        raise ValueError(f"{run.path}: no tibial contact pass, so no tibial surface to map")
    surfaces = run.surfaces
    chunks, ids = [], []
    for name in names:
        if name not in surfaces:
            raise ValueError(f"{run.path}: tibial slave surface {name!r} is not in /mesh/surfaces")
        faces = surfaces[name]
        chunks.append(np.hstack([np.full((faces.shape[0], 1), faces.shape[1]), faces]).ravel())
        ids.append(faces.ravel())
    return np.concatenate(chunks).astype(np.int64), np.unique(np.concatenate(ids))


def pressure_maps(
    run: RunFile | str | Path,
    state_indices: Sequence[int],
    out_png: str | Path,
    *,
    deformed: bool = True,
    panel_size: tuple[int, int] = (420, 460),
    cmap: str = "jet",
) -> Path:
    """Tibial contact pressure maps of several states side by side.

    Parameters
    ----------
    run
        An open run file or its path.
    state_indices
        States to draw, left to right (e.g. 15 N m varus, 0, 15 N m valgus).
    out_png
        PNG file to write (folders are created).
    deformed
        Draw at the deformed position X + u (else the reference position).
    panel_size
        Pixels (width, height) per panel.
    cmap
        Matplotlib colour map name.

    Returns
    -------
    pathlib.Path
        The PNG written.

    Raises
    ------
    RuntimeError
        If pyvista is missing or off-screen rendering fails here.
    """
    if isinstance(run, (str, Path)):
        with RunFile(run) as opened:
            return pressure_maps(opened, state_indices, out_png, deformed=deformed, panel_size=panel_size, cmap=cmap)
    indices = [int(i) for i in state_indices]
    if not indices:
        raise ValueError("state_indices: give at least one state")
    try:
        import pyvista as pv
    except ImportError as exc:  # pragma: no cover - pyvista is a dependency
        raise RuntimeError(f"pressure_maps needs pyvista: {exc}") from exc

    faces, surf_nodes = _tibial_faces(run)
    attrs = run.model_attrs
    medial = np.asarray(attrs["medial_axis"], dtype=np.float64)
    anterior = np.asarray(attrs["anterior_axis"], dtype=np.float64)
    proximal = np.asarray(attrs["proximal_axis"], dtype=np.float64)
    nodes = run.nodes

    panels = []
    for i in indices:
        state = run.state(i)
        _, pressure = nodal_tibial_load(run, state)
        points = nodes + state["u"] if deformed else nodes
        panels.append((float(state["moment_Nm"]), points, pressure))
    top = max(float(p[surf_nodes].max()) for _, _, p in panels)
    clim = (0.0, top if top > 0.0 else 1.0)

    ref = nodes[surf_nodes]
    centre = ref.mean(axis=0)
    span = float(np.ptp(ref, axis=0).max()) or 1.0
    # camera on the proximal axis looking down it, anterior up: image right = forward x up = anterior x proximal
    medial_right = float(medial @ np.cross(anterior, proximal)) > 0.0
    side_text = {"right_edge": "M" if medial_right else "L", "left_edge": "L" if medial_right else "M"}

    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    with off_screen("pressure_maps", out):
        plotter = pv.Plotter(shape=(1, len(panels)), off_screen=True,
                             window_size=(panel_size[0] * len(panels), panel_size[1]), border=False)
        try:
            for k, (moment, points, pressure) in enumerate(panels):
                plotter.subplot(0, k)
                mesh = pv.PolyData(np.asarray(points, dtype=np.float64), faces)
                mesh.point_data["pressure (MPa)"] = pressure
                plotter.add_mesh(
                    mesh, scalars="pressure (MPa)", clim=clim, cmap=cmap, show_edges=False,
                    show_scalar_bar=k == len(panels) // 2,  # one bar, under the middle panel: the scale is shared
                    scalar_bar_args={"title": "pressure (MPa)", "vertical": False, "fmt": "%.2f", "color": "black",
                                     "position_x": 0.15, "position_y": 0.02, "width": 0.7, "height": 0.1},
                )
                for position, text in side_text.items():
                    plotter.add_text(text, position=position, font_size=16, color="black")
                plotter.add_text(moment_title(moment), position="upper_edge", font_size=12, color="black")
                plotter.set_background("white")
                plotter.camera_position = [tuple(centre + 4.0 * span * proximal), tuple(centre), tuple(anterior)]
                plotter.reset_camera()
                plotter.camera.zoom(0.95)
            plotter.screenshot(str(out))
        finally:
            plotter.close()
    return out


@contextmanager
def off_screen(what: str, out: Path):
    """pyvista off screen for the block inside, VTK's warnings quiet (:func:`_quiet_vtk_warnings`);
    a failure becomes one RuntimeError naming ``what`` and the picture ``out``."""
    import pyvista as pv

    was_off_screen, logger = pv.OFF_SCREEN, _quiet_vtk_warnings()
    pv.OFF_SCREEN = True
    try:
        yield
    except Exception as exc:
        raise RuntimeError(f"{what}: off-screen rendering to {out} failed ({type(exc).__name__}: {exc}); "
                           "a VTK with OSMesa/EGL or an X server is needed") from exc
    finally:
        pv.OFF_SCREEN = was_off_screen
        if logger is not None:
            logger[0].SetStderrVerbosity(logger[1])



def _quiet_vtk_warnings():
    """Raise VTK's stderr threshold to errors while rendering off screen: its render-window
    chain first tries an X server and warns "bad X server connection" before falling back to
    EGL or OSMesa, which render the same picture. Returns (vtkLogger, previous verbosity), or
    None where this VTK has no vtkLogger."""
    try:
        from vtkmodules.vtkCommonCore import vtkLogger
    except ImportError:  # pragma: no cover - every VTK 9 has it
        return None
    previous = vtkLogger.GetCurrentVerbosityCutoff()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    return vtkLogger, previous

