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
import os
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np

from runtime.caseio import as_dict
from runtime.checkpoint import has_checkpoint
from runtime.errors import CaseError, RunDirError

__all__ = ["check_run_dir", "check_output", "prepare_run_dir", "RunWriter", "resume_run_writer",
           "recover_output", "read_lattice", "read_diagnostics", "write_summary",
           "write_resolved_case"]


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
    return _write_atomically(Path(out_dir) / "summary.json",
                             json.dumps(clean, indent=2, default=_json_default) + "\n")


def write_resolved_case(out_dir, case) -> Path:
    """Write ``case.resolved.json``: every parameter of the run, defaults included."""
    return _write_atomically(Path(out_dir) / "case.resolved.json",
                             json.dumps(as_dict(case), indent=2, default=_json_default) + "\n")


def _write_atomically(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` so that a kill leaves the old file or the new one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def _xdmf_number_type(arr: np.ndarray) -> tuple[str, int]:
    if arr.dtype.kind == "f":
        return "Float", arr.dtype.itemsize
    if arr.dtype.kind in "iu":
        return ("UInt" if arr.dtype.kind == "u" else "Int"), arr.dtype.itemsize
    raise TypeError(f"cannot describe dtype {arr.dtype} in XDMF")


class RunWriter:
    """One HDF5 file with its XDMF index for a run (or for one participant of a run).

    The file survives any kill of the writing process (``kill -9``, a timeout, a crash):
    between two writes it is closed and complete, and a write never touches it.  Each
    write (a frame, or a batch of diagnostics rows) goes into a second copy of the file,
    ``.<name>.h5.spare``, which then takes the place of ``<name>.h5`` by a rename (the
    earlier file is kept by a hard link until then); the write is then repeated on the
    earlier file, which becomes the next spare.  A reader opening ``<name>.h5`` at any
    moment therefore sees a complete file holding every write that had returned, and
    the XDMF index (replaced atomically after each write) never names a frame that is
    not in the file.  The cost: every write is done twice and the spare takes the
    file's size on disk while the run goes (removed by :meth:`close`).  A reader that
    keeps the file open across writes keeps reading the version it opened, except
    that the catch-up write may change it once that version has become the spare.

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
        self.spare_path, self.prev_path = _shadow_paths(self.dir, name)
        self.spacing = float(spacing)
        self.origin = tuple(float(o) for o in origin)
        for p in (self.spare_path, self.prev_path):
            p.unlink(missing_ok=True)
        tmp = self.dir / f".{name}.h5.new"
        h5py.File(tmp, "w").close()
        os.replace(tmp, self.h5_path)
        self.closed = False
        self.writes = 0
        self._lattice_frames: list[tuple[int, float, dict]] = []
        self._mesh_frames: list[tuple[int, float, dict]] = []
        self._mesh_topology: tuple[str, tuple] | None = None
        self._triangles: np.ndarray | None = None
        self._diag_rows: list[dict] = []
        self._diag_keys: list[str] | None = None
        self._diag_count = 0
        self._flush_every = int(diag_flush_every)
        self._deferred: list | None = None

    def _commit_deferred(self) -> None:
        """Apply the writes collected since ``self._deferred = []`` in one go (a restart's
        copy of the earlier frames), then copy the file into the spare."""
        writes, self._deferred = self._deferred or [], None
        if not writes:
            return

        def write(f):
            for w in writes:
                w(f)

        self._commit(write)

    def _commit(self, write) -> None:
        """Apply ``write(h5file)`` to the spare, swap it in, then catch the old file up."""
        if self.closed:
            raise ValueError(f"{self.h5_path.name}: the writer is closed")
        if self._deferred is not None:
            self._deferred.append(write)
            return
        if not self.spare_path.exists():
            shutil.copyfile(self.h5_path, self.spare_path)
        try:
            with h5py.File(self.spare_path, "a", locking=False) as f:
                write(f)
        except BaseException:
            self.spare_path.unlink(missing_ok=True)  # copied again from the file next time
            raise
        self.prev_path.unlink(missing_ok=True)
        try:
            os.link(self.h5_path, self.prev_path)
        except OSError:  # no hard links on this file system: a short window without the file
            os.replace(self.h5_path, self.prev_path)
        os.replace(self.spare_path, self.h5_path)
        os.replace(self.prev_path, self.spare_path)
        try:
            with h5py.File(self.spare_path, "a", locking=False) as f:
                write(f)
        except BaseException:
            self.spare_path.unlink(missing_ok=True)
            raise
        self.writes += 1

    # -- lattice fields -------------------------------------------------
    def write_lattice(self, step: int, time: float, fields: dict) -> None:
        """Store lattice fields of one frame (complete in the file when this returns).

        Parameters
        ----------
        step, time : int, float
            Frame label.
        fields : dict of str to ndarray
            Scalars of shape ``(nx, ny, nz)`` or vectors of shape ``(3, nx, ny, nz)``;
            all of one frame share the lattice shape.
        """
        shape = None
        meta = {}
        datasets = {}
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
            datasets[key] = (data, "zyx" if kind == "Scalar" else "zyx,component")
            meta[key] = (kind, data.shape, data.dtype)

        def write(f):
            grp = f.require_group(f"fields/{step:09d}")
            grp.attrs["time"] = time
            for key, (data, order) in datasets.items():
                grp.create_dataset(key, data=data).attrs["axis_order"] = order

        self._commit(write)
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
        topology = self._mesh_topology
        new_topology = self._triangles is None or not np.array_equal(self._triangles, triangles)
        if new_topology:
            topology = (f"mesh/topology_{step:09d}", triangles.shape)
        meta = {}
        datasets = {"points": points}
        for center, data, n in (("Node", point_data or {}, len(points)),
                                ("Cell", cell_data or {}, len(triangles))):
            for key, arr in data.items():
                arr = np.ascontiguousarray(arr)
                if arr.shape[0] != n or arr.ndim not in (1, 2):
                    raise ValueError(f"mesh {center.lower()} data {key!r}: shape {arr.shape}, "
                                     f"expected ({n},) or ({n}, k)")
                datasets[f"{center.lower()}/{key}"] = arr
                kind = "Scalar" if arr.ndim == 1 else ("Vector" if arr.shape[1] == 3 else "Matrix")
                meta[key] = (center, kind, arr.shape, arr.dtype)

        def write(f):
            if new_topology and topology[0] not in f:
                f.create_dataset(topology[0], data=triangles)
            grp = f.require_group(f"mesh/{step:09d}")
            grp.attrs["time"] = time
            for key, arr in datasets.items():
                grp.create_dataset(key, data=arr)

        self._commit(write)
        if new_topology:
            self._mesh_topology, self._triangles = topology, triangles.copy()
        self._mesh_frames.append((step, float(time), {"topology": self._mesh_topology,
                                                      "npoints": len(points), "data": meta}))
        self._write_xdmf()

    # -- diagnostics -------------------------------------------------------
    def diagnostics(self, step: int, time: float, **scalars) -> None:
        """Append one row of the diagnostics time series (group ``diagnostics/``).

        Rows reach the file in batches of ``diag_flush_every`` (and at :meth:`flush`,
        :meth:`close`).
        """
        row = {"step": step, "time": time, **scalars}
        if self._diag_keys is None:
            self._diag_keys = list(row)
        elif list(row) != self._diag_keys:
            raise ValueError(f"diagnostics keys changed: {list(row)} != {self._diag_keys}")
        self._diag_rows.append(row)
        if len(self._diag_rows) >= self._flush_every:
            self.flush()

    def flush(self) -> None:
        """Append the buffered diagnostics rows to the file (complete when this returns)."""
        if not self._diag_rows or self.closed:
            return
        keys = list(self._diag_keys)
        columns = {key: np.array([r[key] for r in self._diag_rows],
                                 dtype=np.int64 if key == "step" else np.float64)
                   for key in keys}
        start = self._diag_count

        def write(f):
            grp = f.require_group("diagnostics")
            grp.attrs["keys"] = json.dumps(keys)  # HDF5 lists them sorted
            for key, values in columns.items():
                if key not in grp:
                    grp.create_dataset(key, shape=(0,), dtype=values.dtype, maxshape=(None,),
                                       chunks=(1024,))
                d = grp[key]
                d.resize((start + len(values),))
                d[start:] = values

        self._commit(write)
        self._diag_count += len(self._diag_rows)
        self._diag_rows.clear()

    def close(self) -> None:
        """Write the buffered diagnostics rows and the final XDMF index; drop the spare."""
        if not self.closed:
            self.flush()
            self.closed = True
            self.spare_path.unlink(missing_ok=True)
            self._write_xdmf()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- XDMF index --------------------------------------------------------
    def _write_xdmf(self) -> None:
        if self._deferred is not None:  # frames not yet in the file
            return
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


def _shadow_paths(out_dir, name: str) -> tuple[Path, Path]:
    """The spare copy and the swap link of ``<name>.h5`` (see :class:`RunWriter`)."""
    out = Path(out_dir)
    return out / f".{name}.h5.spare", out / f".{name}.h5.prev"


def _readable(path: Path) -> bool:
    try:
        with h5py.File(path, "r"):
            return True
    except (OSError, ValueError):
        return False


def recover_output(out_dir, name: str) -> Path | None:
    """The complete ``<name>.h5`` of a run that was killed, or None when there is none.

    :class:`RunWriter` keeps ``<name>.h5`` complete at every moment; a kill on a file
    system without hard links, in the instant between two renames, leaves it as
    ``.<name>.h5.prev`` instead, which is moved back.  The spare copy (perhaps in the
    middle of a write) is removed.  A file that HDF5 cannot open (written by an earlier
    version of the writer) is kept as ``.<name>.h5.broken`` and None returned.
    """
    out = Path(out_dir)
    main = out / f"{name}.h5"
    spare, prev = _shadow_paths(out, name)
    if not main.exists() and prev.exists() and _readable(prev):
        os.replace(prev, main)
    for p in (spare, prev):
        p.unlink(missing_ok=True)
    if not main.exists():
        return None
    if not _readable(main):
        os.replace(main, out / f".{name}.h5.broken")
        return None
    return main


def _batch(writer, frames: int = 16) -> None:
    """Commit a restart's copied frames every ``frames`` frames (bounded memory)."""
    if len(writer._deferred) >= frames:
        writer._commit_deferred()
        writer._deferred = []


def resume_run_writer(out_dir, name: str, step: int, **kwargs) -> RunWriter:
    """A :class:`RunWriter` continuing ``<name>.h5`` of an interrupted run (a restart).

    The lattice frames, mesh frames and diagnostics rows of the earlier file up to
    ``step`` (inclusive) are copied into a new file, later ones dropped, so the file
    holds one series without the frames the interrupted run wrote after its
    checkpoint, whatever moment the run was stopped at (:func:`recover_output`).
    The earlier file is kept as ``.<name>.h5.before-restart`` until the copy is done
    (and used again if a restart was interrupted while copying).  An earlier file
    that cannot be read is reported on stderr and the new file starts empty.
    """
    out = Path(out_dir)
    src, old = out / f"{name}.h5", out / f".{name}.h5.before-restart"
    if not (old.is_file() and _readable(old)):
        old.unlink(missing_ok=True)
        if recover_output(out, name) is None:
            if (out / f".{name}.h5.broken").exists():
                sys.stderr.write(f"[coupler] {name}.h5 of the interrupted run cannot be read "
                                 f"(kept as .{name}.h5.broken); its frames before step {step} "
                                 "are not in the new file\n")
            return RunWriter(out, name, **kwargs)
        src.replace(old)
    writer = RunWriter(out, name, **kwargs)
    writer._deferred = []
    with h5py.File(old, "r") as f:
        frames = sorted(int(k) for k in f["fields"]) if "fields" in f else []
        for s in (s for s in frames if s <= step):
            g = f[f"fields/{s:09d}"]
            data = {}
            for key, d in g.items():
                a = d[...]
                data[key] = (np.transpose(a, (3, 2, 1, 0)) if a.ndim == 4 else a.T)
            writer.write_lattice(s, float(g.attrs["time"]), data)
            _batch(writer)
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
            _batch(writer)
        if "diagnostics" in f:
            d = f["diagnostics"]
            keys = json.loads(d.attrs["keys"]) if "keys" in d.attrs else list(d)
            cols = {k: d[k][...] for k in keys}
            for i in np.nonzero(cols["step"] <= step)[0]:
                writer.diagnostics(**{k: (int(cols[k][i]) if k == "step" else float(cols[k][i]))
                                      for k in keys})
    writer.flush()
    writer._commit_deferred()
    writer._write_xdmf()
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
