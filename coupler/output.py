"""Run folders and output files: HDF5 with an XDMF index, diagnostics, summary.

Layout of one run folder::

    DIR/case.resolved.json    the fully resolved case
    DIR/<name>.h5             fields, meshes and the diagnostics time series
    DIR/<name>.xdmf           index that ParaView opens (lattice and/or mesh series)
    DIR/summary.json          scalar results of the run

Lattice fields are given to :meth:`RunWriter.write_lattice` in the project's
``(nx, ny, nz)`` / ``(3, nx, ny, nz)`` layout and stored in the HDF5 file in the
XDMF/VTK order (slowest axis z, fastest x: ``(nz, ny, nx)`` and
``(nz, ny, nx, 3)``), so ParaView shows them with the right axes;
:func:`read_lattice` gives them back in the project's layout.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import h5py
import numpy as np

from coupler.caseio import as_dict
from coupler.errors import CaseError, RunDirError

__all__ = ["check_run_dir", "check_output", "prepare_run_dir", "RunWriter", "resume_run_writer",
           "read_lattice", "read_diagnostics", "write_summary", "write_resolved_case"]


def check_run_dir(path, force: bool = False) -> Path:
    """Refuse an output folder that holds an earlier run, without writing anything.

    Raises
    ------
    RunDirError
        If ``path`` exists, is not empty and ``force`` is false, or is a file.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunDirError(f"--out {path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not force:
        names = sorted(p.name for p in path.iterdir())[:4]
        raise RunDirError(f"--out {path}: folder holds an earlier run ({', '.join(names)}, ...); "
                          "choose another folder or pass --force to overwrite it")
    return path


def check_output(path, participant: str, force: bool = False, restart: bool = False) -> Path:
    """The checks a solver's command line makes on ``--out`` before any work starts.

    With ``restart`` the folder must hold a checkpoint of ``participant`` in
    ``checkpoints/`` (and ``force`` is refused); otherwise :func:`check_run_dir` applies.

    Raises
    ------
    CaseError
        ``--restart`` with ``--force``, or no checkpoint to restart from.
    RunDirError
        See :func:`check_run_dir`.
    """
    from coupler.checkpoint import has_checkpoint

    path = Path(path)
    if not restart:
        return check_run_dir(path, force)
    if force:
        raise CaseError("--restart and --force exclude each other")
    if not has_checkpoint(path / "checkpoints", participant):
        raise CaseError(f"--restart: no checkpoint of {participant!r} in {path}/checkpoints")
    return path


def prepare_run_dir(path, force: bool = False) -> Path:
    """Check (see :func:`check_run_dir`), then create or empty the output folder.

    Call it only after the case has been validated: nothing is written before.
    """
    path = check_run_dir(path, force)
    if path.is_dir() and force:
        for child in path.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    path.mkdir(parents=True, exist_ok=True)
    return path


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return as_dict(obj)


def write_summary(out_dir, summary: dict) -> Path:
    """Write ``summary.json`` (scalar results; numpy scalars converted; NaN kept as null)."""
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
             for k, v in summary.items()}
    path = Path(out_dir) / "summary.json"
    path.write_text(json.dumps(clean, indent=2, default=_json_default) + "\n")
    return path


def write_resolved_case(out_dir, case) -> Path:
    """Write ``case.resolved.json``: every parameter of the run, defaults included."""
    path = Path(out_dir) / "case.resolved.json"
    path.write_text(json.dumps(as_dict(case), indent=2, default=_json_default) + "\n")
    return path


def _xdmf_number_type(arr: np.ndarray) -> tuple[str, int]:
    if arr.dtype.kind == "f":
        return "Float", arr.dtype.itemsize
    if arr.dtype.kind in "iu":
        return ("UInt" if arr.dtype.kind == "u" else "Int"), arr.dtype.itemsize
    raise TypeError(f"cannot describe dtype {arr.dtype} in XDMF")


class RunWriter:
    """One HDF5 file with its XDMF index for a run (or for one participant of a run).

    Parameters
    ----------
    out_dir : path-like
        The run folder (already prepared with :func:`prepare_run_dir`).
    name : str
        Base name of the files: ``<name>.h5`` and ``<name>.xdmf``.
    spacing : float
        Lattice spacing written into the XDMF geometry (1 in lattice units).
    origin : tuple of float
        Position of node (0, 0, 0).
    diag_flush_every : int
        Diagnostics rows kept in memory before they are appended to the file.
    """

    def __init__(self, out_dir, name: str, spacing: float = 1.0,
                 origin=(0.0, 0.0, 0.0), diag_flush_every: int = 100):
        self.dir = Path(out_dir)
        self.name = name
        self.h5_path = self.dir / f"{name}.h5"
        self.xdmf_path = self.dir / f"{name}.xdmf"
        self.spacing = float(spacing)
        self.origin = tuple(float(o) for o in origin)
        self.file = h5py.File(self.h5_path, "w")
        self._lattice_frames: list[tuple[int, float, dict]] = []
        self._mesh_frames: list[tuple[int, float, dict]] = []
        self._mesh_topology: tuple[str, tuple] | None = None
        self._diag_rows: list[dict] = []
        self._diag_keys: list[str] | None = None
        self._flush_every = int(diag_flush_every)

    # -- lattice fields -------------------------------------------------
    def write_lattice(self, step: int, time: float, fields: dict) -> None:
        """Store lattice fields of one frame.

        Parameters
        ----------
        step, time : int, float
            Frame label.
        fields : dict of str to ndarray
            Scalars of shape ``(nx, ny, nz)`` or vectors of shape ``(3, nx, ny, nz)``;
            all of one frame share the lattice shape.
        """
        grp = self.file.require_group(f"fields/{step:09d}")
        grp.attrs["time"] = time
        shape = None
        meta = {}
        for key, arr in fields.items():
            arr = np.asarray(arr)
            if arr.ndim == 4 and arr.shape[0] == 3:
                data = np.ascontiguousarray(np.transpose(arr, (3, 2, 1, 0)))
                kind, grid = "Vector", arr.shape[1:]
            elif arr.ndim == 3:
                data = np.ascontiguousarray(arr.T)
                kind, grid = "Scalar", arr.shape
            else:
                raise ValueError(f"lattice field {key!r}: shape {arr.shape} is neither "
                                 "(nx, ny, nz) nor (3, nx, ny, nz)")
            if shape is None:
                shape = grid
            elif grid != shape:
                raise ValueError(f"lattice field {key!r}: shape {grid} differs from {shape}")
            dset = grp.create_dataset(key, data=data)
            dset.attrs["axis_order"] = "zyx" if kind == "Scalar" else "zyx,component"
            meta[key] = (kind, data.shape, data.dtype)
        self._lattice_frames.append((step, float(time), {"shape": shape, "fields": meta}))
        self._write_xdmf()

    # -- membrane meshes -------------------------------------------------
    def write_mesh(self, step: int, time: float, points, triangles,
                   point_data: dict | None = None, cell_data: dict | None = None) -> None:
        """Store one frame of a triangle mesh with point and cell data.

        Triangles are stored once and again only when they change.
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"mesh points: shape {points.shape}, expected (N, 3)")
        if triangles.ndim != 2 or triangles.shape[1] != 3:
            raise ValueError(f"mesh triangles: shape {triangles.shape}, expected (M, 3)")
        if (self._mesh_topology is None
                or not np.array_equal(self.file[self._mesh_topology[0]], triangles)):
            path = f"mesh/topology_{step:09d}"
            self.file.create_dataset(path, data=triangles)
            self._mesh_topology = (path, triangles.shape)
        grp = self.file.require_group(f"mesh/{step:09d}")
        grp.attrs["time"] = time
        grp.create_dataset("points", data=points)
        meta = {}
        for center, data, n in (("Node", point_data or {}, len(points)),
                                ("Cell", cell_data or {}, len(triangles))):
            for key, arr in data.items():
                arr = np.ascontiguousarray(arr)
                if arr.shape[0] != n or arr.ndim not in (1, 2):
                    raise ValueError(f"mesh {center.lower()} data {key!r}: shape {arr.shape}, "
                                     f"expected ({n},) or ({n}, k)")
                grp.create_dataset(f"{center.lower()}/{key}", data=arr)
                kind = "Scalar" if arr.ndim == 1 else ("Vector" if arr.shape[1] == 3 else "Matrix")
                meta[key] = (center, kind, arr.shape, arr.dtype)
        self._mesh_frames.append((step, float(time), {"topology": self._mesh_topology,
                                                      "npoints": len(points), "data": meta}))
        self._write_xdmf()

    # -- diagnostics -------------------------------------------------------
    def diagnostics(self, step: int, time: float, **scalars) -> None:
        """Append one row of the diagnostics time series (group ``diagnostics/``)."""
        row = {"step": step, "time": time, **scalars}
        if self._diag_keys is None:
            self._diag_keys = list(row)
        elif list(row) != self._diag_keys:
            raise ValueError(f"diagnostics keys changed: {list(row)} != {self._diag_keys}")
        self._diag_rows.append(row)
        if len(self._diag_rows) >= self._flush_every:
            self.flush()

    def flush(self) -> None:
        """Append buffered diagnostics rows to the file and flush it to disk."""
        if self._diag_rows:
            grp = self.file.require_group("diagnostics")
            grp.attrs["keys"] = json.dumps(self._diag_keys)  # HDF5 lists them sorted
            for key in self._diag_keys:
                values = np.array([r[key] for r in self._diag_rows],
                                  dtype=np.int64 if key == "step" else np.float64)
                if key not in grp:
                    grp.create_dataset(key, data=values, maxshape=(None,), chunks=(1024,))
                else:
                    d = grp[key]
                    n = d.shape[0]
                    d.resize((n + len(values),))
                    d[n:] = values
            self._diag_rows.clear()
        self.file.flush()

    def close(self) -> None:
        """Flush, close the HDF5 file and write the final XDMF index."""
        if self.file.id.valid:
            self.flush()
            self.file.close()
            self._write_xdmf()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- XDMF index --------------------------------------------------------
    def _write_xdmf(self) -> None:
        h5 = self.h5_path.name
        out = ['<?xml version="1.0" ?>', '<Xdmf Version="3.0">', "<Domain>"]
        if self._lattice_frames:
            out.append('<Grid Name="lattice" GridType="Collection" CollectionType="Temporal">')
            for step, time, meta in self._lattice_frames:
                nx, ny, nz = meta["shape"]
                ox, oy, oz = self.origin
                d = self.spacing
                out += [f'<Grid Name="lattice_{step}" GridType="Uniform">',
                        f'<Time Value="{time!r}"/>',
                        f'<Topology TopologyType="3DCoRectMesh" Dimensions="{nz} {ny} {nx}"/>',
                        '<Geometry GeometryType="ORIGIN_DXDYDZ">',
                        f'<DataItem Format="XML" Dimensions="3">{oz!r} {oy!r} {ox!r}</DataItem>',
                        f'<DataItem Format="XML" Dimensions="3">{d!r} {d!r} {d!r}</DataItem>',
                        "</Geometry>"]
                for key, (kind, shape, dtype) in meta["fields"].items():
                    nt, prec = _xdmf_number_type(np.empty(0, dtype))
                    dims = " ".join(map(str, shape))
                    out += [f'<Attribute Name="{key}" AttributeType="{kind}" Center="Node">',
                            f'<DataItem Format="HDF" NumberType="{nt}" Precision="{prec}" '
                            f'Dimensions="{dims}">{h5}:/fields/{step:09d}/{key}</DataItem>',
                            "</Attribute>"]
                out.append("</Grid>")
            out.append("</Grid>")
        if self._mesh_frames:
            out.append('<Grid Name="membrane" GridType="Collection" CollectionType="Temporal">')
            for step, time, meta in self._mesh_frames:
                topo, tshape = meta["topology"]
                n = meta["npoints"]
                out += [f'<Grid Name="membrane_{step}" GridType="Uniform">',
                        f'<Time Value="{time!r}"/>',
                        f'<Topology TopologyType="Triangle" NumberOfElements="{tshape[0]}">',
                        f'<DataItem Format="HDF" NumberType="Int" Precision="8" '
                        f'Dimensions="{tshape[0]} 3">{h5}:/{topo}</DataItem>',
                        "</Topology>",
                        '<Geometry GeometryType="XYZ">',
                        f'<DataItem Format="HDF" NumberType="Float" Precision="8" '
                        f'Dimensions="{n} 3">{h5}:/mesh/{step:09d}/points</DataItem>',
                        "</Geometry>"]
                for key, (center, kind, shape, dtype) in meta["data"].items():
                    nt, prec = _xdmf_number_type(np.empty(0, dtype))
                    dims = " ".join(map(str, shape))
                    out += [f'<Attribute Name="{key}" AttributeType="{kind}" Center="{center}">',
                            f'<DataItem Format="HDF" NumberType="{nt}" Precision="{prec}" '
                            f'Dimensions="{dims}">{h5}:/mesh/{step:09d}/{center.lower()}/{key}</DataItem>',
                            "</Attribute>"]
                out.append("</Grid>")
            out.append("</Grid>")
        out += ["</Domain>", "</Xdmf>", ""]
        tmp = self.xdmf_path.with_suffix(".xdmf.tmp")
        tmp.write_text("\n".join(out))
        tmp.replace(self.xdmf_path)


def resume_run_writer(out_dir, name: str, step: int, **kwargs) -> RunWriter:
    """A :class:`RunWriter` continuing ``<name>.h5`` of an interrupted run (a restart).

    The lattice frames, mesh frames and diagnostics rows of the earlier file up to
    ``step`` (inclusive) are copied into a new file, later ones dropped, so the file
    holds one series without the frames the interrupted run wrote after its
    checkpoint.  The earlier file is kept as ``.<name>.h5.before-restart`` until the
    copy is done (and used again if a restart was interrupted while copying).
    """
    import h5py

    out = Path(out_dir)
    src, old = out / f"{name}.h5", out / f".{name}.h5.before-restart"
    if not old.is_file():
        if not src.is_file():
            return RunWriter(out, name, **kwargs)
        src.replace(old)
    writer = RunWriter(out, name, **kwargs)
    with h5py.File(old, "r") as f:
        frames = sorted(int(k) for k in f["fields"]) if "fields" in f else []
        for s in (s for s in frames if s <= step):
            g = f[f"fields/{s:09d}"]
            data = {}
            for key, d in g.items():
                a = d[...]
                data[key] = (np.transpose(a, (3, 2, 1, 0)) if a.ndim == 4 else a.T)
            writer.write_lattice(s, float(g.attrs["time"]), data)
        mesh = f["mesh"] if "mesh" in f else {}
        topologies = sorted(int(k[9:]) for k in mesh if k.startswith("topology_"))
        for s in sorted(int(k) for k in mesh if k.isdigit()):
            if s > step:
                continue
            g = mesh[f"{s:09d}"]
            topo = max(t for t in topologies if t <= s)
            writer.write_mesh(s, float(g.attrs["time"]), g["points"][...],
                              mesh[f"topology_{topo:09d}"][...],
                              point_data={k: v[...] for k, v in g.get("node", {}).items()},
                              cell_data={k: v[...] for k, v in g.get("cell", {}).items()})
        if "diagnostics" in f:
            d = f["diagnostics"]
            keys = json.loads(d.attrs["keys"]) if "keys" in d.attrs else list(d)
            cols = {k: d[k][...] for k in keys}
            for i in np.nonzero(cols["step"] <= step)[0]:
                writer.diagnostics(**{k: (int(cols[k][i]) if k == "step" else float(cols[k][i]))
                                      for k in keys})
    writer.flush()
    old.unlink()
    return writer


def read_lattice(h5_path, step: int | None = None, name: str = "velocity") -> np.ndarray:
    """Read a lattice field back in the project's layout.

    Parameters
    ----------
    h5_path : path-like
        A file written by :class:`RunWriter`.
    step : int, optional
        The frame; the last one when omitted.
    name : str
        Field name.

    Returns
    -------
    ndarray
        ``(nx, ny, nz)`` for a scalar, ``(3, nx, ny, nz)`` for a vector.
    """
    with h5py.File(h5_path, "r") as f:
        frames = sorted(f["fields"])
        key = frames[-1] if step is None else f"{step:09d}"
        data = f[f"fields/{key}/{name}"][...]
    if data.ndim == 4:
        return np.ascontiguousarray(np.transpose(data, (3, 2, 1, 0)))
    return np.ascontiguousarray(data.T)


def read_diagnostics(h5_path) -> dict[str, np.ndarray]:
    """The diagnostics time series of a run file as a dict of 1-D arrays."""
    with h5py.File(h5_path, "r") as f:
        if "diagnostics" not in f:
            return {}
        return {k: v[...] for k, v in f["diagnostics"].items()}
