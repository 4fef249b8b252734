"""The run file: one HDF5 file per run, written state by state, readable without Taichi.

Generic layout (schema ``tiknee-run/1``; any model writes it; all floating-point data float64,
all ids int64 and 0-based)::

    /                        attrs: schema = "tiknee-run/1", tiknee_version, units (JSON:
                             {"length": "mm", "force": "N", "stress": "MPa", "moment": "N mm",
                             "time": "s", "mass": "tonne", "angle": "deg"}), scenario_name,
                             scenario (JSON of the scenario settings dict), created (ISO 8601, UTC),
                             plus any extra metadata attrs (backend, arch (the Taichi arch that
                             ran), precision, build_s; a run resumes only with the precision,
                             backend and arch it was made with)
    /mesh/nodes              (n, 3) reference node coordinates, mm
    /mesh/parts/<part>/cells (m, k) node ids per cell; attr cell_type (meshio name: "hexahedron", "tetra")
    /mesh/node_sets/<name>   (j,) node ids
    /mesh/surfaces/<name>    (f, 3) or (f, 4) node ids of the faces
    /model                   attrs: n_elements, n_nodes, and the model's own (dt_stable, dt (s),
                             dt_controlling: what sets the time step)
    /model/landmarks/<name>  (3,) reference coordinates, mm
    /model/contact/<pass>/slave_nodes  (k,) node ids of the pass's slave nodes
    /model/contact/<pass>/slave_area   (k,) tributary area per slave node, mm^2
                             attrs: slave_surface, master_surface (names in /mesh/surfaces), and
                             an extension's flags
    /model/ligaments         attr names (list of str; row order of every state's ligament_force;
                             empty for a model without ligaments)
    /states/0000, /states/0001, ...   one group per converged state, 4-digit index, in order
        attrs: name, n_steps, time (s), residual, disp_change, kinetic_energy, internal_energy
               (mJ), ke_ie_ratio, wall_s, dt (s) (:data:`STATE_ATTRS`); those the runner adds:
               damping_c (1/s), converged (False: stalled below the acceptance limit),
               creep_jumps and creep_undone (the creep jumps kept and undone,
               :class:`~tiknee.solver.creep.CreepJump`), parent (the state it started from, -1:
               the reference state); any extra attrs; and
               complete = True, written LAST
        u                    (n, 3) displacements, mm
        contact/<pass>/fn        (k,) normal force per slave node, N (>= 0)
        contact/<pass>/pressure  (k,) contact pressure per slave node, MPa
        contact/<pass>/gap       (k,) gap per slave node, mm
        elements/<part>/stress          (m, 6) Cauchy stress per element of a deformable part, MPa,
                                 Voigt order xx, yy, zz, yz, xz, xy (the volume average over the
                                 element's integration points)
        elements/<part>/energy_density  (m,) strain energy density, MPa (mJ/mm^3 of reference volume)
        elements/<part>/fibre_stress    (m,) normal Cauchy stress along the deformed fibre, MPa
                                 (fibre-reinforced parts only)
        restart/<key>        arrays the solver needs to resume exactly (opaque here)

The knee scenarios extend it (:mod:`tiknee.knee.runfile` documents and checks the extension):
the knee's axes and centre on /model, a ``tibial`` flag on the contact passes, moment_Nm and
axial_N on every state, and the ligament, attachment and kinematics datasets.

Optional root attrs: ``planned_states`` (int, the states the run means to write; a reader of a
shorter run knows it is incomplete) and ``failure`` (JSON: ``state``, ``name``, ``error``,
``message`` of the state that ended the run; removed when a later state is written).

Element and restart arrays are stored gzip-compressed (lossless, with the byte shuffle). Every
state keeps its element arrays; restart arrays are kept only for the states a resume can start
from: a writer told which (``write_state(keep_restarts=...)``, as the sweep does) drops the
others, so a finished sweep keeps none.

Crash safety: the file on disk is only ever replaced whole. Every change (the file's creation,
each state, a failure record) makes a new version of the file in memory, whose bytes are written
to ``<name>.part`` beside it, synced to disk and renamed over the run file (``os.replace``,
atomic on POSIX); a write so needs room for both files on disk for a moment. A process
killed at any moment, or a write that fails (a full disk), leaves the previous file intact: every
state finished before it stays readable, and a ``.part`` file left behind is removed by the next
writer. A state counts only once its ``complete`` attr is set (files of older writers could hold
an unfinished one; :meth:`RunWriter.resume` drops it, :class:`RunFile` ignores it).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Mapping

import h5py
import numpy as np

import tiknee

SCHEMA = "tiknee-run/1"
"""Value of the root ``schema`` attr of files written by this module."""

UNITS = {"length": "mm", "force": "N", "stress": "MPa", "moment": "N mm", "time": "s", "mass": "tonne", "angle": "deg"}
"""Units of every quantity in a run file (stored as JSON in the root ``units`` attr)."""

KINEMATICS_NAMES = ("flexion_deg", "varus_deg", "internal_rotation_deg", "medial_mm", "anterior_mm", "distraction_mm")
"""Order of the 6 entries of a state's ``kinematics`` dataset."""

STATE_ATTRS = (
    "name", "n_steps", "time", "residual", "disp_change", "kinetic_energy", "internal_energy", "ke_ie_ratio",
    "wall_s", "dt",
)
"""Attrs every state must carry (``complete`` is added by the writer); an extension may require more."""

MODEL_AXES = ("knee_centre", "medial_axis", "anterior_axis", "proximal_axis")
"""Model attrs checked as (3,) vectors in the reference frame where given; the axes must be unit vectors."""

NODES_PER_CELL = {"tetra": 4, "hexahedron": 8, "wedge": 6, "pyramid": 5, "tetra10": 10, "hexahedron20": 20}
"""Cell types (meshio names) a part may have, with their node counts."""

_ROOT_ATTRS = ("schema", "tiknee_version", "units", "scenario_name", "scenario", "created", "planned_states", "failure")


class RunFileError(ValueError):
    """A run file is missing a group, breaks the schema, or is asked to do something it cannot."""


class ScenarioMismatchError(RunFileError):
    """A run is resumed with scenario settings other than those stored in its file."""


class RunFileWriteError(RunFileError):
    """Writing to a run file failed (e.g. a full disk); the file keeps what it held before."""


RESTART_COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
"""h5py dataset options of the restart arrays: lossless gzip (level 4) after a byte shuffle."""


NUMERIC_METADATA = ("precision", "backend", "arch")
"""Metadata attrs that change a run's numbers: a run resumes only with the values it was made with."""


# --------------------------------------------------------------------------------------------
# small helpers shared by the writer and the reader


def _state_key(index: int) -> str:
    return f"{index:04d}"


def _json_default(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    raise TypeError(f"scenario value {obj!r} of type {type(obj).__name__} cannot be written as JSON")


def scenario_json(scenario: Mapping[str, Any]) -> str:
    """The canonical JSON text of a scenario settings dict (sorted keys; tuples become lists, dataclasses dicts)."""
    return json.dumps(dict(scenario), sort_keys=True, default=_json_default)


def _diff_keys(stored: Any, given: Any, prefix: str = "") -> list[str]:
    """Dotted key paths at which two JSON-decoded values differ."""
    if isinstance(stored, dict) and isinstance(given, dict):
        out: list[str] = []
        for key in sorted(set(stored) | set(given)):
            path = f"{prefix}.{key}" if prefix else str(key)
            if key not in stored:
                out.append(f"{path} (not in file)")
            elif key not in given:
                out.append(f"{path} (only in file)")
            else:
                out.extend(_diff_keys(stored[key], given[key], path))
        return out
    return [] if stored == given else [prefix or "<root>"]


def _as_array(value: Any, where: str) -> np.ndarray:
    """float64 for floating data, int64 for integers, bool kept; anything else is an error."""
    arr = np.asarray(value)
    if arr.dtype == np.bool_:
        return arr
    if np.issubdtype(arr.dtype, np.integer):
        return arr.astype(np.int64)
    if np.issubdtype(arr.dtype, np.floating):
        return arr.astype(np.float64)
    raise RunFileError(f"{where}: expected a numeric array, got dtype {arr.dtype}")


def _attr_value(value: Any, where: str) -> Any:
    """An attr value h5py can store: str, bool, int64, float64, numeric arrays, lists of str."""
    if isinstance(value, (str, bool, np.bool_)):
        return value
    if isinstance(value, (int, np.integer)):
        return np.int64(value)
    if isinstance(value, (float, np.floating)):
        return np.float64(value)
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True, default=_json_default)
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
        return np.array(value, dtype=h5py.string_dtype())
    return _as_array(value, where)


def _decode_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray) and value.dtype.kind == "O":
        return [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in value]
    return value


def _attrs(obj: h5py.HLObject) -> dict[str, Any]:
    return {k: _decode_attr(v) for k, v in obj.attrs.items()}


def _write_tree(group: h5py.Group, data: Mapping[str, Any], where: str, **options: Any) -> None:
    """Write a nested dict: dicts become groups, everything else datasets (``options`` go to
    ``create_dataset`` for arrays of more than one element, e.g. compression)."""
    for key, value in data.items():
        if "/" in key or not key:
            raise RunFileError(f"{where}: bad dataset name {key!r}")
        if isinstance(value, Mapping):
            _write_tree(group.require_group(key), value, f"{where}/{key}", **options)
        else:
            arr = _as_array(value, f"{where}/{key}")
            group.create_dataset(key, data=arr, **(options if arr.size > 1 else {}))


def _read_tree(group: h5py.Group) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, item in group.items():
        out[key] = _read_tree(item) if isinstance(item, h5py.Group) else item[()]
    return out


def _complete_indices(f: h5py.File) -> list[int]:
    states = f.get("states")
    if states is None:
        return []
    out = []
    for key, g in states.items():
        if not (key.isdigit() and isinstance(g, h5py.Group)):
            raise RunFileError(f"{f.filename}: /states/{key} is not a state group (expected /states/0000, ...)")
        flag = g.attrs.get("complete", False)
        if not isinstance(flag, (bool, np.bool_)):
            raise RunFileError(f"{f.filename}: /states/{key} has a 'complete' attr that is not a boolean")
        if flag:
            out.append(int(key))
    return sorted(out)


def _part_path(path: Path) -> Path:
    return path.with_name(path.name + ".part")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _replace_atomically(path: Path, fill) -> None:
    """Build a new file with ``fill(h5py.File)`` in memory, write its bytes to ``path``'s
    ``.part`` sibling, sync it and rename it over ``path``; on any error (or interruption) the
    ``.part`` file is removed and ``path`` is left as it was. Errors of the file system are raised
    as :class:`RunFileWriteError`.

    The file is built in memory (HDF5's core driver, no backing store) so that HDF5 itself never
    writes to the disk: a write that fails (a full disk) fails in a plain ``write`` of bytes, not
    inside HDF5, which cannot close a file whose flush failed and crashes the process later."""
    part = _part_path(path)
    try:
        with h5py.File(part.name, "w", driver="core", backing_store=False) as dst:
            fill(dst)
            dst.flush()
            image = dst.id.get_file_image()
        with open(part, "wb") as fh:
            fh.write(image)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(part, path)
        try:
            _fsync(path.parent)
        except OSError:  # some file systems cannot sync a directory; the rename is done
            pass
    except BaseException as exc:
        part.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise RunFileWriteError(f"{path}: writing failed: {_os_reason(exc, path)}") from exc
        raise


def _os_reason(exc: OSError, path: Path) -> str:
    """A short reason for a failed write: the system's own message where HDF5's long one holds it."""
    text = exc.strerror or str(exc)
    found = re.search(r"error message = '([^']*)'", text)
    reason = found.group(1) if found else text.strip().splitlines()[0][:200]
    if "No space" not in reason and _disk_full(path):
        reason = f"{reason} (no space left on device)"
    return reason


def _disk_full(path: Path) -> bool:
    """Whether ``path``'s file system has no room left (h5py reports a full disk only as a failed write)."""
    try:
        st = os.statvfs(path.parent)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < 1 << 20


def _copy_run(src: h5py.File, dst: h5py.File, keep_restarts: set[int] | None) -> None:
    """Copy a run file's attrs, mesh, model and complete states (with the restart arrays of
    ``keep_restarts`` only; None: of all) into an empty file."""
    for name in src.attrs:
        dst.attrs.create(name, src.attrs[name], dtype=src.attrs.get_id(name).dtype)
    for name, item in src.items():
        if name != "states":
            src.copy(item, dst, name=name)
    states = dst.create_group("states")
    for key, g in src.get("states", {}).items():
        if not bool(g.attrs.get("complete", False)):
            continue
        if keep_restarts is None or int(key) in keep_restarts or "restart" not in g:
            src.copy(g, states, name=key)
            continue
        new = states.create_group(key, track_order=True)
        for item in g:
            if item != "restart":
                g.copy(g[item], new, name=item)
        for name in g.attrs:
            new.attrs.create(name, g.attrs[name], dtype=g.attrs.get_id(name).dtype)


# --------------------------------------------------------------------------------------------
# writer


class RunWriter:
    """Write a run file: mesh and model once (:meth:`create`), then one converged state at a time.

    Use :meth:`create` for a new run and :meth:`resume` to continue one; do not call the
    constructor directly. A context manager: the file is closed on exit.
    """

    def __init__(self, file: h5py.File, path: Path) -> None:
        self._f = file
        self.path = path
        self._n_nodes = int(file["mesh/nodes"].shape[0])
        self._n_lig = len(_decode_attr(file["model/ligaments"].attrs.get("names", np.array([], dtype=object))))
        self._pass_sizes = {name: int(g["slave_nodes"].shape[0]) for name, g in file["model/contact"].items()}
        self._part_sizes = {name: int(g["cells"].shape[0]) for name, g in file["mesh/parts"].items()}
        self.required_state_attrs: tuple[str, ...] = STATE_ATTRS

    # ---- construction

    @classmethod
    def create(
        cls,
        path: str | Path,
        *,
        mesh_nodes: np.ndarray,
        parts: Mapping[str, tuple[str, np.ndarray]],
        model_attrs: Mapping[str, Any],
        scenario_name: str,
        scenario: Mapping[str, Any],
        node_sets: Mapping[str, np.ndarray] | None = None,
        surfaces: Mapping[str, np.ndarray] | None = None,
        landmarks: Mapping[str, np.ndarray] | None = None,
        contact_passes: Mapping[str, Mapping[str, Any]] | None = None,
        ligament_names: list[str] | tuple[str, ...] = (),
        metadata: Mapping[str, Any] | None = None,
        overwrite: bool = False,
        planned_states: int | None = None,
        required_model_attrs: Iterable[str] = (),
        required_state_attrs: Iterable[str] = (),
    ) -> "RunWriter":
        """Create a run file and write the mesh and the model data.

        Parameters
        ----------
        path
            File to create; an existing file is an error unless ``overwrite``.
        mesh_nodes
            (n, 3) reference node coordinates, mm.
        parts
            Part name -> (meshio cell type, (m, k) node ids).
        model_attrs
            Stored as given; ``n_elements`` and ``n_nodes`` default to the mesh's counts, and those
            of :data:`MODEL_AXES` given are checked ((3,), axes of unit length).
        scenario_name, scenario
            Name and settings dict of the scenario (stored as JSON; :meth:`resume` compares it).
        node_sets, surfaces, landmarks
            Name -> node ids; name -> (f, 3) or (f, 4) face node ids; name -> (3,) point, mm.
        contact_passes
            Pass name -> dict with ``slave_nodes`` (k,), ``slave_area`` (k,) mm^2, ``slave_surface``,
            ``master_surface`` (names in ``surfaces``) and ``tibial`` (bool).
        ligament_names
            Row order of the states' ``ligament_force``.
        metadata
            Extra root attrs (e.g. ``backend``, ``precision``); may not reuse a schema attr name.
        overwrite
            Replace an existing file (the old one stays until the new one is complete on disk).
        planned_states
            How many states the run means to write (root attr ``planned_states``).
        required_model_attrs, required_state_attrs
            What an extension requires beyond the generic layout (the knee's:
            :data:`tiknee.knee.runfile.KNEE_MODEL_ATTRS` and ``KNEE_STATE_ATTRS``); the writer
            checks them at :meth:`create` and at each :meth:`write_state`.

        Returns
        -------
        RunWriter
            Open for :meth:`write_state`.
        """
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path}: run file exists; use RunWriter.resume or overwrite=True")
        nodes = _as_array(mesh_nodes, "mesh_nodes").astype(np.float64)
        if nodes.ndim != 2 or nodes.shape[1] != 3:
            raise RunFileError(f"mesh_nodes: shape {nodes.shape}, expected (n, 3)")
        n = nodes.shape[0]
        surfaces = dict(surfaces or {})
        metadata = dict(metadata or {})
        clash = sorted(set(metadata) & set(_ROOT_ATTRS))
        if clash:
            raise RunFileError(f"metadata: keys {clash} are reserved root attrs of the run file")

        def ids(value: Any, where: str, ndim: int) -> np.ndarray:
            arr = _as_array(value, where)
            if not np.issubdtype(arr.dtype, np.integer) or arr.ndim != ndim:
                raise RunFileError(f"{where}: expected {ndim}-D integer node ids, got {arr.dtype} shape {arr.shape}")
            if arr.size and (arr.min() < 0 or arr.max() >= n):
                raise RunFileError(f"{where}: node ids outside 0..{n - 1} (min {arr.min()}, max {arr.max()})")
            return arr

        if planned_states is not None and not (isinstance(planned_states, (int, np.integer)) and planned_states >= 1):
            raise RunFileError(f"planned_states = {planned_states!r}: expected an integer >= 1")

        def fill(f: h5py.File) -> None:
            f.attrs["schema"] = SCHEMA
            f.attrs["tiknee_version"] = tiknee.__version__
            f.attrs["units"] = json.dumps(UNITS)
            f.attrs["scenario_name"] = str(scenario_name)
            f.attrs["scenario"] = scenario_json(scenario)
            f.attrs["created"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
            if planned_states is not None:
                f.attrs["planned_states"] = np.int64(planned_states)
            for key, value in metadata.items():
                f.attrs[key] = _attr_value(value, f"metadata[{key!r}]")

            mesh = f.create_group("mesh")
            mesh.create_dataset("nodes", data=nodes)
            n_cells = 0
            for name, (cell_type, cells) in parts.items():
                if cell_type not in NODES_PER_CELL:
                    raise RunFileError(f"part {name!r}: cell type {cell_type!r}, "
                                       f"expected one of {sorted(NODES_PER_CELL)}")
                arr = ids(cells, f"part {name!r} cells", 2)
                if arr.shape[1] != NODES_PER_CELL[cell_type]:
                    raise RunFileError(
                        f"part {name!r}: {arr.shape[1]} nodes per {cell_type} cell, "
                        f"expected {NODES_PER_CELL[cell_type]}"
                    )
                g = mesh.create_group(f"parts/{name}")
                g.create_dataset("cells", data=arr)
                g.attrs["cell_type"] = cell_type
                n_cells += arr.shape[0]
            mesh.require_group("parts")
            sets = mesh.create_group("node_sets")
            for name, value in (node_sets or {}).items():
                sets.create_dataset(name, data=ids(value, f"node set {name!r}", 1))
            surfs = mesh.create_group("surfaces")
            for name, value in surfaces.items():
                arr = ids(value, f"surface {name!r}", 2)
                if arr.shape[1] not in (3, 4):
                    raise RunFileError(f"surface {name!r}: {arr.shape[1]} nodes per face, expected 3 or 4")
                surfs.create_dataset(name, data=arr)

            model = f.create_group("model")
            missing = [k for k in required_model_attrs if k not in model_attrs]
            if missing:
                raise RunFileError(f"model_attrs: missing {missing}")
            for key in (k for k in MODEL_AXES if k in model_attrs):
                vec = np.asarray(model_attrs[key], dtype=np.float64)
                if vec.shape != (3,):
                    raise RunFileError(f"model_attrs[{key!r}]: shape {vec.shape}, expected (3,)")
                if key.endswith("_axis") and abs(np.linalg.norm(vec) - 1.0) > 1e-9:
                    raise RunFileError(f"model_attrs[{key!r}] = {vec.tolist()}: not a unit vector")
            attrs = {"n_elements": n_cells, "n_nodes": n, **dict(model_attrs)}
            if int(attrs["n_nodes"]) != n:
                raise RunFileError(f"model_attrs['n_nodes'] = {attrs['n_nodes']}, but the mesh has {n} nodes")
            for key, value in attrs.items():
                model.attrs[key] = _attr_value(value, f"model_attrs[{key!r}]")
            marks = model.create_group("landmarks")
            for name, value in (landmarks or {}).items():
                point = np.asarray(value, dtype=np.float64)
                if point.shape != (3,):
                    raise RunFileError(f"landmark {name!r}: shape {point.shape}, expected (3,)")
                marks.create_dataset(name, data=point)
            contact = model.create_group("contact")
            for name, spec in (contact_passes or {}).items():
                need = ("slave_nodes", "slave_area", "slave_surface", "master_surface")
                lacking = [k for k in need if k not in spec]
                if lacking:
                    raise RunFileError(f"contact pass {name!r}: missing {lacking}")
                slave = ids(spec["slave_nodes"], f"contact pass {name!r} slave_nodes", 1)
                area = np.asarray(spec["slave_area"], dtype=np.float64)
                if area.shape != slave.shape:
                    raise RunFileError(f"contact pass {name!r}: slave_area shape {area.shape}, "
                                       f"slave_nodes {slave.shape}")
                for key in ("slave_surface", "master_surface"):
                    if spec[key] not in surfaces:
                        raise RunFileError(f"contact pass {name!r}: {key} {spec[key]!r} "
                                           "is not a surface in /mesh/surfaces")
                g = contact.create_group(name)
                g.create_dataset("slave_nodes", data=slave)
                g.create_dataset("slave_area", data=area)
                g.attrs["slave_surface"] = str(spec["slave_surface"])
                g.attrs["master_surface"] = str(spec["master_surface"])
                for key, value in spec.items():  # an extension's flags (the knee's "tibial")
                    if key not in need:
                        g.attrs[key] = _attr_value(value, f"contact pass {name!r} {key}")
            lig = model.create_group("ligaments")
            lig.attrs["names"] = np.array([str(s) for s in ligament_names], dtype=h5py.string_dtype())
            f.create_group("states")

        _part_path(path).unlink(missing_ok=True)
        _replace_atomically(path, fill)
        writer = cls(h5py.File(path, "r"), path)
        writer.required_state_attrs = STATE_ATTRS + tuple(a for a in required_state_attrs if a not in STATE_ATTRS)
        return writer

    @classmethod
    def resume(cls, path: str | Path, scenario: Mapping[str, Any],
               metadata: Mapping[str, Any] | None = None, required_state_attrs: Iterable[str] = ()) -> "RunWriter":
        """Open an existing run file to continue the run.

        Parameters
        ----------
        path
            The run file.
        scenario
            The settings of the run being resumed; must equal those stored in the file.
        metadata
            The resuming run's metadata attrs; those of :data:`NUMERIC_METADATA` (precision,
            backend and arch, which change the numbers) must equal the stored ones where both are given.
        required_state_attrs
            An extension's state attrs, as at :meth:`create`.

        Returns
        -------
        RunWriter
            With the incomplete state (if any) deleted; :attr:`n_complete` states remain.

        Raises
        ------
        ScenarioMismatchError
            If the stored scenario differs (names the differing keys).
        RunFileError
            If the file is not a run file, or its complete states are not 0..n-1.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no run file to resume")
        _part_path(path).unlink(missing_ok=True)  # left by a process killed while writing
        f = _open_h5(path)
        try:
            check_resumable(f, path, scenario, metadata)
            unfinished = [k for k, g in f["states"].items() if not bool(g.attrs.get("complete", False))]
            done = _complete_indices(f)
            if done != list(range(len(done))):
                raise RunFileError(f"{path}: complete states {done} are not 0..{len(done) - 1}")
        except BaseException:
            f.close()
            raise
        if unfinished:  # a file of an older, in-place writer: rewrite it without them
            f.close()
            with h5py.File(path, "r") as old:
                _replace_atomically(path, lambda dst: _copy_run(old, dst, None))
            f = h5py.File(path, "r")
        writer = cls(f, path)
        writer.required_state_attrs = STATE_ATTRS + tuple(a for a in required_state_attrs if a not in STATE_ATTRS)
        return writer

    # ---- state access

    @property
    def n_complete(self) -> int:
        """Number of complete states in the file (the next index to write)."""
        return len(_complete_indices(self._f))

    def _state(self, index: int) -> h5py.Group:
        g = self._f.get(f"states/{_state_key(index)}")
        if g is None or not bool(g.attrs.get("complete", False)):
            raise RunFileError(f"{self.path}: no complete state {index} (/states/{_state_key(index)})")
        return g

    def restart(self, index: int) -> dict[str, np.ndarray]:
        """The ``restart`` arrays of complete state ``index``."""
        g = self._state(index)
        return _read_tree(g["restart"]) if "restart" in g else {}

    def state_attrs(self, index: int) -> dict[str, Any]:
        """The attrs of complete state ``index``."""
        return _attrs(self._state(index))

    def write_state(
        self,
        index: int,
        attrs: Mapping[str, Any],
        datasets: Mapping[str, Any],
        restart: Mapping[str, np.ndarray] | None = None,
        keep_restarts: Iterable[int] | None = None,
    ) -> None:
        """Write one converged state: the file is replaced by one with the state added, atomically.

        Parameters
        ----------
        index
            State index; must be the next one (:attr:`n_complete`).
        attrs
            At least :data:`STATE_ATTRS`; extra scalar or string attrs are kept.
        datasets
            Nested dict of arrays (dicts become groups); must hold ``u`` (n, 3). ``contact/<pass>/*``
            (k,), ``ligament_force`` (n_lig, 3), ``kinematics`` (6,), ``attachment_force`` (3,)
            are checked against the model when present.
        restart
            Arrays the solver needs to resume exactly from this state (stored compressed).
        keep_restarts
            The earlier states whose restart arrays the file keeps (None: all); a run passes the
            states a resume may still start from, so the others' arrays are dropped.

        Raises
        ------
        RunFileError
            If the state ``index`` is already complete, is not the next index, or data are missing
            or of the wrong shape (the message names the state and the item).
        RunFileWriteError
            If the file system fails (a full disk): the file keeps the states it had.
        """
        where = f"{self.path}: state {index}"
        done = self.n_complete
        key = _state_key(index)
        states = self._f["states"]
        if key in states and bool(states[key].attrs.get("complete", False)):
            raise RunFileError(f"{where} is complete; refusing to overwrite it")
        if index != done:
            raise RunFileError(f"{where}: states are written in order; the next index is {done}")
        missing = [k for k in self.required_state_attrs if k not in attrs]
        if missing:
            raise RunFileError(f"{where}: missing attrs {missing}")
        if "complete" in attrs:
            raise RunFileError(f"{where}: 'complete' is set by the writer, not passed in attrs")
        self._check_datasets(where, datasets)
        attr_values = {k: _attr_value(v, f"{where} attr {k!r}") for k, v in attrs.items()}
        keep = None if keep_restarts is None else {int(i) for i in keep_restarts}

        def fill(src: h5py.File, dst: h5py.File) -> None:
            _copy_run(src, dst, keep)
            if "failure" in dst.attrs:  # the run has moved past the state that failed
                del dst.attrs["failure"]
            g = dst["states"].create_group(key, track_order=True)  # attrs listed in write order: complete last
            _write_tree(g, {k: v for k, v in datasets.items() if k != "elements"}, f"{where}")
            if "elements" in datasets:
                _write_tree(g.create_group("elements"), datasets["elements"], f"{where} elements",
                            **RESTART_COMPRESSION)
            if "kinematics" in g:
                g["kinematics"].attrs["names"] = np.array(KINEMATICS_NAMES, dtype=h5py.string_dtype())
            if restart:
                _write_tree(g.create_group("restart"), restart, f"{where} restart", **RESTART_COMPRESSION)
            for k, v in attr_values.items():
                g.attrs[k] = v
            g.attrs["complete"] = True

        self._commit(fill)

    def record_failure(self, state: int, name: str, error: str, message: str) -> None:
        """Record in the file (root attr ``failure``, JSON) that state ``state`` (``name``)
        failed with ``error`` (the exception's class name) and ``message``; the states before it
        stay as they are. A later :meth:`write_state` removes the record."""
        text = json.dumps({"state": int(state), "name": str(name), "error": str(error), "message": str(message)})

        def fill(src: h5py.File, dst: h5py.File) -> None:
            _copy_run(src, dst, None)
            dst.attrs["failure"] = text

        self._commit(fill)

    def _commit(self, fill) -> None:
        """Replace the file on disk by the new version ``fill(src, dst)`` writes into ``dst`` from
        the current one, ``src`` (:func:`_replace_atomically`)."""
        self._f.close()
        try:
            with h5py.File(self.path, "r") as src:
                _replace_atomically(self.path, lambda dst: fill(src, dst))
        finally:
            self._f = h5py.File(self.path, "r")

    def _check_datasets(self, where: str, datasets: Mapping[str, Any]) -> None:
        if "u" not in datasets:
            raise RunFileError(f"{where}: missing dataset 'u'")
        shapes = {"u": (self._n_nodes, 3), "ligament_force": (self._n_lig, 3), "kinematics": (6,),
                  "attachment_force": (3,)}
        for name, shape in shapes.items():
            if name in datasets and np.shape(datasets[name]) != shape:
                raise RunFileError(f"{where}: {name} shape {np.shape(datasets[name])}, expected {shape}")
        for part, arrays in dict(datasets.get("elements", {})).items():
            if part not in self._part_sizes:
                raise RunFileError(f"{where}: elements/{part}: no such part; the mesh has {sorted(self._part_sizes)}")
            for aname, arr in arrays.items():
                expected = (self._part_sizes[part], 6) if aname == "stress" else (self._part_sizes[part],)
                if np.shape(arr) != expected:
                    raise RunFileError(f"{where}: elements/{part}/{aname} shape {np.shape(arr)}, expected {expected}")
        for pname, arrays in dict(datasets.get("contact", {})).items():
            if pname not in self._pass_sizes:
                raise RunFileError(f"{where}: contact pass {pname!r} is not in /model/contact "
                                   f"{sorted(self._pass_sizes)}")
            for aname, arr in arrays.items():
                if np.shape(arr) != (self._pass_sizes[pname],):
                    raise RunFileError(
                        f"{where}: contact/{pname}/{aname} shape {np.shape(arr)}, expected ({self._pass_sizes[pname]},)"
                    )

    # ---- closing

    def close(self) -> None:
        """Close the file (idempotent); everything written is already on disk."""
        if self._f.id.valid:
            self._f.close()

    def __enter__(self) -> "RunWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _check_schema(f: h5py.File, path: Path) -> None:
    schema = _decode_attr(f.attrs.get("schema", ""))
    if schema != SCHEMA:
        raise RunFileError(f"{path}: schema {schema!r}, expected {SCHEMA!r} (not a tiknee run file?)")
    missing = [g for g in ("mesh", "mesh/nodes", "mesh/parts", "model", "states") if g not in f]
    if missing:
        raise RunFileError(f"{path}: not a complete tiknee run file (missing /{', /'.join(missing)})")


def _open_h5(path: Path) -> h5py.File:
    """Open a run file read-only; a missing file, a folder or bytes that are not HDF5 raise one
    :class:`RunFileError` naming the path (HDF5 data are only read as data: nothing is executed)."""
    if path.is_dir():
        raise RunFileError(f"{path}: is a folder, expected a run file (for example OUT/run.h5)")
    if not path.exists():
        raise RunFileError(f"{path}: no such run file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        size = path.stat().st_size
        what = "an empty file" if size == 0 else f"not a readable HDF5 file ({size} bytes; damaged or truncated?)"
        raise RunFileError(f"{path}: {what}") from exc


def _stored_scenario(f: h5py.File, path: Path) -> Any:
    try:
        return json.loads(_decode_attr(f.attrs["scenario"]))
    except (KeyError, ValueError, TypeError) as exc:
        raise RunFileError(f"{path}: its scenario attr is missing or not JSON") from exc


def check_resumable(f: h5py.File, path: Path, scenario: Mapping[str, Any],
                    metadata: Mapping[str, Any] | None = None) -> None:
    """Raise :class:`ScenarioMismatchError` unless the run in ``f`` can be continued with
    ``scenario`` and ``metadata`` (same settings; same :data:`NUMERIC_METADATA` where both give one)."""
    _check_schema(f, path)
    stored = _stored_scenario(f, path)
    given = json.loads(scenario_json(scenario))
    diff = _diff_keys(stored, given)
    if diff:
        shown = ", ".join(_describe_diff(stored, given, k) for k in diff[:4]) + (", ..." if len(diff) > 4 else "")
        raise ScenarioMismatchError(f"{path}: made with other settings ({shown}); resume with the run's own "
                                    "settings, or start a new run with --overwrite or another --out")
    for key in NUMERIC_METADATA:
        if key in f.attrs and key in (metadata or {}):
            was, now = _decode_attr(f.attrs[key]), metadata[key]
            if str(was) != str(now):
                raise ScenarioMismatchError(f"{path}: the run was made with {key} {was!r}, resumed with "
                                            f"{now!r}; its states would mix the two")


def _describe_diff(stored: Any, given: Any, key: str) -> str:
    """``key: file X, given Y`` for a dotted key of :func:`_diff_keys`."""
    def at(tree: Any, dotted: str) -> Any:
        for part in dotted.split(" ")[0].split("."):
            if not isinstance(tree, dict) or part not in tree:
                return "-"
            tree = tree[part]
        return tree

    def short(v: Any) -> str:
        text = json.dumps(v)
        return text if len(text) <= 40 else text[:37] + "..."

    if key == "<root>":
        return "scenario"
    return f"{key}: file {short(at(stored, key))}, given {short(at(given, key))}"


def check_resume(path: str | Path, scenario: Mapping[str, Any], metadata: Mapping[str, Any] | None = None) -> int:
    """Check, without changing it, that the run file ``path`` can be resumed with ``scenario``
    and ``metadata``; returns its number of complete states. Raises :class:`RunFileError`
    (:class:`ScenarioMismatchError` for other settings) naming the file."""
    path = Path(path)
    with _open_h5(path) as f:
        try:
            check_resumable(f, path, scenario, metadata)
            done = _complete_indices(f)
        except RunFileError:
            raise
        except (KeyError, ValueError, TypeError, OSError) as exc:
            raise RunFileError(f"{path}: damaged run file ({type(exc).__name__}: {exc})") from exc
        if done != list(range(len(done))):
            raise RunFileError(f"{path}: complete states {done} are not 0..{len(done) - 1}; the file is damaged")
        return len(done)


# --------------------------------------------------------------------------------------------
# reader


class RunFile:
    """Read a run file (read-only); only complete states are visible.

    Parameters
    ----------
    path
        The run file.

    Examples
    --------
    >>> with RunFile("run.h5") as run:                      # doctest: +SKIP
    ...     fn = run.state(0)["contact"]["tibia_femur"]["fn"]
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f = _open_h5(self.path)
        try:
            _check_schema(self._f, self.path)
            done = _complete_indices(self._f)
        except (KeyError, ValueError, OSError) as exc:
            self._f.close()
            if isinstance(exc, RunFileError):
                raise
            raise RunFileError(f"{self.path}: damaged run file ({exc})") from exc
        except BaseException:
            self._f.close()
            raise
        # a gap means a damaged file: the states after it are not trusted
        self._n = next((i for i, j in enumerate(done) if i != j), len(done))

    def _group(self, name: str) -> h5py.Group:
        g = self._f.get(name)
        if g is None:
            raise RunFileError(f"{self.path}: missing group /{name}")
        return g

    @property
    def n_states(self) -> int:
        """Number of complete states (0..n_states-1)."""
        return self._n

    @property
    def meta(self) -> dict[str, Any]:
        """Root attrs, with ``units`` and ``scenario`` decoded from JSON."""
        out = _attrs(self._f)
        for key in ("units", "scenario", "failure"):
            if key in out:
                try:
                    out[key] = json.loads(out[key])
                except (TypeError, ValueError) as exc:
                    raise RunFileError(f"{self.path}: its root attr {key!r} is not JSON") from exc
        return out

    @property
    def planned_states(self) -> int | None:
        """How many states the run meant to write (None: not recorded)."""
        v = self._f.attrs.get("planned_states")
        return None if v is None else int(v)

    @property
    def failure(self) -> dict[str, Any] | None:
        """The failure that ended the run (``state``, ``name``, ``error``, ``message``), or None."""
        v = self._f.attrs.get("failure")
        if v is None:
            return None
        try:
            out = json.loads(_decode_attr(v))
        except ValueError as exc:
            raise RunFileError(f"{self.path}: its failure attr is not JSON") from exc
        return out if isinstance(out, dict) else {"message": str(out)}

    @property
    def model_attrs(self) -> dict[str, Any]:
        """Attrs of /model (knee_centre, axes, n_elements, n_nodes, ...)."""
        return _attrs(self._group("model"))

    @property
    def nodes(self) -> np.ndarray:
        """(n, 3) reference node coordinates, mm."""
        mesh = self._group("mesh")
        if "nodes" not in mesh:
            raise RunFileError(f"{self.path}: missing dataset /mesh/nodes")
        return mesh["nodes"][()]

    @property
    def parts(self) -> dict[str, tuple[str, np.ndarray]]:
        """Part name -> (meshio cell type, (m, k) node ids)."""
        return {
            name: (_decode_attr(g.attrs["cell_type"]), g["cells"][()])
            for name, g in self._group("mesh/parts").items()
        }

    @property
    def node_sets(self) -> dict[str, np.ndarray]:
        """Node set name -> node ids."""
        return _read_tree(self._group("mesh/node_sets"))

    @property
    def surfaces(self) -> dict[str, np.ndarray]:
        """Surface name -> (f, 3) or (f, 4) face node ids."""
        return _read_tree(self._group("mesh/surfaces"))

    @property
    def landmarks(self) -> dict[str, np.ndarray]:
        """Landmark name -> (3,) reference coordinates, mm."""
        return _read_tree(self._group("model/landmarks"))

    @property
    def contact_passes(self) -> dict[str, dict[str, Any]]:
        """Pass name -> dict(slave_nodes, slave_area, slave_surface, master_surface, tibial)."""
        return {name: {**_read_tree(g), **_attrs(g)} for name, g in self._group("model/contact").items()}

    @property
    def ligament_names(self) -> list[str]:
        """Row order of the states' ``ligament_force``."""
        names = _decode_attr(self._group("model/ligaments").attrs.get("names", np.array([], dtype=object)))
        return list(names)

    def _state(self, index: int) -> h5py.Group:
        if not 0 <= index < self._n:
            raise RunFileError(f"{self.path}: no complete state {index} ({self._n} complete states)")
        return self._group(f"states/{_state_key(index)}")

    def state_attrs(self, index: int) -> dict[str, Any]:
        """Attrs of state ``index`` (no arrays read)."""
        return _attrs(self._state(index))

    def state(self, index: int, *, restart: bool = False) -> dict[str, Any]:
        """Attrs and arrays of state ``index`` in one nested dict.

        Parameters
        ----------
        index
            State index, 0..n_states-1.
        restart
            Also read the ``restart`` group.

        Returns
        -------
        dict
            Attrs (``moment_Nm``, ...) and datasets (``u``, ``contact`` -> pass -> ``fn`` ...).
        """
        g = self._state(index)
        out = _attrs(g)
        try:
            for key, item in g.items():
                if key == "restart" and not restart:
                    continue
                if key in out:
                    raise RunFileError(f"{self.path}: state {index} has both an attr and a dataset named {key!r}")
                out[key] = _read_tree(item) if isinstance(item, h5py.Group) else item[()]
        except (OSError, KeyError) as exc:
            raise RunFileError(f"{self.path}: state {index} cannot be read, the file is damaged ({exc})") from exc
        return out

    @property
    def moments(self) -> np.ndarray:
        """moment_Nm of each complete state (varus positive), float64."""
        return np.array([float(self._state(i).attrs["moment_Nm"]) for i in range(self._n)], dtype=np.float64)

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._f.id.valid:
            self._f.close()

    def __enter__(self) -> "RunFile":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
