"""Figs. 9-12 and 15 of the reference study from a run's written fields: damage and solute maps.

    .venv/bin/python docs/paper/maps.py RUN_DIR --out docs/paper/fig10 --figure 10
    .venv/bin/python docs/paper/maps.py RUN_DIR --out docs/paper/fig12 --figure 12 \\
        --times 0.30,0.61,0.90

Figs. 9 (Re 0.4) and 10 (Re 40): the membrane damage ``d`` (per triangle, ``cell/damage`` of
``membrane.h5``) on the deformed cell at each time, (a) seen from the y-axis (the half of the
surface facing +y, projected on the x-z plane) with the trajectory of the cell's mass centre
(``membrane.cx``, ``membrane.cz`` of ``run.h5``) as a line, (b) seen from the x-axis (the half
facing +x, towards the opposite inlet, projected on the y-z plane). The triangles are drawn
back to front with the back faces left out (painter's algorithm on a 2-D projection).
Fig. 15 (Re 80, the spiral regime) is the same damage figure at the study's t1-t3 of that
figure (0.30, 0.77, 1.50), with the trajectory drawn in both views (``membrane.cy`` for (b)).

Figs. 11 (Re 0.4) and 12 (Re 40): the solute concentration ``c`` (``concentration`` of
``transport.h5``, in units of the inflow concentration) inside the cell in its middle planes,
(a) the plane normal to y and (b) the plane normal to x, both through the cell's volume
centroid (linear interpolation between the two node planes around it). Nodes count as inside
where the transport's ``inside`` flag (written with each frame) is set on both of those node
planes; the black line is the membrane cut by the plane, its nodes interpolated linearly in
time between the two membrane frames around the solute frame.

Times are ``t U / l`` with ``t = 0`` when a membrane node first reaches ``x = -l``, and the
exit time, both from ``study.read_run`` (the Fig. 8 definitions). For each requested time the
nearest written frame is used; its own time and step are in each panel's title and in the CSV.
Lengths are in units of ``l`` from the centre of the cross-slot. Written into ``--out``:
``figN.png`` and ``figN.csv`` (one row per panel; columns in ``COLUMNS``):

* ``d_max`` / ``d_mean``: the largest and the area-weighted mean (current areas) triangle damage
  of the frame; ``dmax_rx, dmax_ry, dmax_rz``: where the most damaged triangle sits, its centre
  minus the middle of the cell's bounding box over its half extent along each axis (+-1: the
  extreme points); ``d_cap_xp, d_cap_xm, ...``: the area-weighted mean damage of the triangles
  with ``r_x > 0.9``, ``r_x < -0.9``, ... (the caps at the cell's +x, -x, +y, -y, +z, -z
  extremes); ``cx, cy, cz``: the volume centroid;
* ``c_mean_inside``: c averaged over the inside nodes of the whole lattice (the diagnostics'
  c-bar); ``c_mean_plane``, ``c_max_plane``: over the inside nodes of the plane shown;
  ``cmax_r1, cmax_r2``: where the plane's largest c sits (the plane's two axes, as the r
  above); ``d_near_cmax``: the damage of the triangle nearest that point; the damage columns
  are those of the membrane frame nearer in time, ``membrane_steps`` the frames interpolated.
"""

from __future__ import annotations

import argparse
import csv
import sys
import warnings
from pathlib import Path

import h5py
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import study  # noqa: E402  (the Fig. 8 definitions of t = 0 and the exit)

from runtime.errors import CaseError  # noqa: E402

DAMAGE_FIGURES = {9: 0.4, 10: 40.0, 15: 80.0}
SOLUTE_FIGURES = {11: 0.4, 12: 40.0}
DEFAULT_TIMES = (0.30, 0.61, 0.90)
#: the study's t1-t3 where a figure has its own (Fig. 15's caption)
FIGURE_TIMES = {15: (0.30, 0.77, 1.50)}
COLUMNS = ("figure", "panel", "view", "re", "ca", "eta", "nodes_across", "t_request", "t",
           "frame", "step", "exit_time", "cx", "cy", "cz", "d_max", "d_mean", "dmax_rx",
           "dmax_ry", "dmax_rz", "d_cap_xp", "d_cap_xm", "d_cap_yp", "d_cap_ym", "d_cap_zp",
           "d_cap_zm", "plane", "plane_at",
           "c_mean_inside", "inside_nodes", "c_mean_plane", "c_max_plane", "cmax_r1", "cmax_r2",
           "d_near_cmax", "membrane_steps")
_AXIS = {"x": 0, "y": 1, "z": 2}


def _frames(h5_path, group):
    """Sorted ``(keys, times)`` of the frames under ``group`` (``mesh`` or ``fields``)."""
    with h5py.File(h5_path, "r") as f:
        if group not in f:
            raise CaseError(f"RUN_DIR: {Path(h5_path).name} holds no {group!r} frames")
        keys = sorted(k for k in f[group] if k.isdigit())
        times = np.array([float(f[group][k].attrs["time"]) for k in keys])
    if not keys:
        raise CaseError(f"RUN_DIR: {Path(h5_path).name} holds no {group!r} frames")
    return keys, times


def load_run(run_dir, solute: bool = False) -> dict:
    """What the maps need of a run folder: its record (``study.read_run``), the frame lists and
    the lattice geometry. Raises :class:`CaseError` naming a missing file."""
    run = Path(run_dir)
    need = ["case.resolved.json", "run.h5", "membrane.h5"] + (["transport.h5"] if solute else [])
    if not run.is_dir():
        raise CaseError(f"RUN_DIR: {run} is not a folder")
    for name in need:
        if not (run / name).is_file():
            raise CaseError(f"RUN_DIR: {run} has no {name}")
    import json

    case = json.loads((run / "case.resolved.json").read_text())["extra"]["case"]
    rec = study.read_run(run)
    if rec["t0_step"] is None:
        raise CaseError(f"RUN_DIR: no membrane node reaches x = -l in {run}: t = 0 is undefined")
    lat = case["lattice"]
    shape = lat["shape"]
    out = {"run": run, "rec": rec, "groups": case["groups"], "lattice": lat,
           "l": float(lat["l"]), "spt": float(lat["steps_per_t"]), "t0": float(rec["t0_step"]),
           "centre": np.array([0.5 * (n - 1) for n in shape], dtype=float)}
    out["mesh_keys"], times = _frames(run / "membrane.h5", "mesh")
    out["mesh_t"] = (times - out["t0"]) / out["spt"]
    out["mesh_time"] = times
    if solute:
        out["field_keys"], times = _frames(run / "transport.h5", "fields")
        out["field_t"] = (times - out["t0"]) / out["spt"]
        out["field_time"] = times
    return out


def nearest_frame(t_frames, t, what: str) -> int:
    """Index of the frame nearest ``t``; :class:`CaseError` when ``t`` lies outside the frames
    by more than half their mean spacing."""
    t_frames = np.asarray(t_frames, dtype=float)
    half = 0.5 * (np.ptp(t_frames) / (len(t_frames) - 1) if len(t_frames) > 1 else 0.0)
    if not (t_frames[0] - half <= t <= t_frames[-1] + half):
        raise CaseError(f"--times: t U/l = {t:g} is outside the run's {what} frames "
                        f"(t U/l from {t_frames[0]:.3f} to {t_frames[-1]:.3f})")
    return int(np.argmin(np.abs(t_frames - t)))


def read_mesh(run_dir, key: str):
    """Points, triangles and the per-triangle damage of one membrane frame (a per-node damage is
    averaged onto the triangles)."""
    with h5py.File(Path(run_dir) / "membrane.h5", "r") as f:
        m = f["mesh"]
        g = m[key]
        tops = sorted(k for k in m if k.startswith("topology_") and k[9:] <= key)
        if not tops:
            raise CaseError(f"RUN_DIR: membrane.h5 has no triangles for frame {key}")
        tri = m[tops[-1]][...]
        pts = g["points"][...]
        if "cell" in g and "damage" in g["cell"]:
            d = g["cell/damage"][...]
        elif "node" in g and "damage" in g["node"]:
            d = g["node/damage"][...][tri].mean(axis=1)
        else:
            raise CaseError(f"RUN_DIR: membrane frame {key} has no damage field")
    return pts, tri, np.asarray(d, dtype=float)


def _normals(pts, tri):
    """Triangle normals (length: twice the area), turned outward for the whole closed mesh."""
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    n = np.cross(b - a, c - a)
    if np.einsum("ij,ij->", n, a + b + c) < 0:  # enclosed volume negative: inward ordering
        n = -n
    return n


def volume_centroid(pts, tri):
    """Centroid of the volume enclosed by a closed triangle mesh (sum over the tetrahedra with
    the origin: ``V_k = a.(b x c)/6`` at ``(a + b + c)/4``)."""
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    v = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return (v[:, None] * (a + b + c)).sum(axis=0) / (4.0 * v.sum())


def damage_stats(pts, tri, d) -> dict:
    """The damage columns of the CSV for one frame (module docstring)."""
    n = _normals(pts, tri)
    area = 0.5 * np.linalg.norm(n, axis=1)
    mid, half = 0.5 * (pts.min(axis=0) + pts.max(axis=0)), 0.5 * np.ptp(pts, axis=0)
    r = (pts[tri].mean(axis=1) - mid) / half
    i = int(np.argmax(d))
    out = {"d_max": float(d[i]), "d_mean": float((d * area).sum() / area.sum()),
           "dmax_rx": r[i, 0], "dmax_ry": r[i, 1], "dmax_rz": r[i, 2]}
    for k, ax in enumerate("xyz"):
        for sign, tag in ((1.0, "p"), (-1.0, "m")):
            cap = sign * r[:, k] > 0.9
            out[f"d_cap_{ax}{tag}"] = float((d[cap] * area[cap]).sum() / area[cap].sum())
    return out


def plane_section(pts, tri, axis: int, value: float) -> np.ndarray:
    """Segments ``(K, 2, 3)`` where the plane ``x_axis = value`` cuts the triangles."""
    s = pts[:, axis] - value
    s = np.where(s == 0.0, 1e-12, s)  # a node on the plane counts as just above it
    st, pt = s[tri], pts[tri]
    edges = ((0, 1), (1, 2), (2, 0))
    cross = np.stack([st[:, i] * st[:, j] < 0 for i, j in edges], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):  # edges that do not cross: dropped
        where = np.stack([pt[:, i] + (st[:, i] / (st[:, i] - st[:, j]))[:, None]
                          * (pt[:, j] - pt[:, i]) for i, j in edges], axis=1)
    two = cross.sum(axis=1) == 2
    order = np.argsort(~cross[two], axis=1, kind="stable")[:, :2]
    return np.take_along_axis(where[two], order[:, :, None], axis=1)


def _view_polys(pts, tri, view: str):
    """2-D polygons (in the view's axes) of the faces turned to the viewer, back to front, and
    their triangle indices. ``view="y"``: from +y onto (x, z); ``"x"``: from +x onto (y, z)."""
    n = _normals(pts, tri)
    if view == "y":
        toward, depth, cols = n[:, 1], pts[tri][:, :, 1].mean(axis=1), (0, 2)
    else:
        toward, depth, cols = n[:, 0], pts[tri][:, :, 0].mean(axis=1), (1, 2)
    keep = np.nonzero(toward > 0)[0]
    keep = keep[np.argsort(depth[keep], kind="stable")]
    return pts[tri[keep]][:, :, cols], keep


def _walls(ax):
    """The cross-slot's walls (z = +-l in the inlet arms, x = +-l in the outlet arms)."""
    big = 10.0
    for sx in (-1, 1):
        for sz in (-1, 1):
            ax.plot([sx * 1.0, sx * big], [sz * 1.0, sz * 1.0], color="0.5", lw=0.8)
            ax.plot([sx * 1.0, sx * 1.0], [sz * 1.0, sz * big], color="0.5", lw=0.8)


def _window(boxes, margin):
    lo = np.min([b[0] for b in boxes], axis=0) - margin
    hi = np.max([b[1] for b in boxes], axis=0) + margin
    return lo, hi


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    return v


def write_csv(path, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k)) for k in COLUMNS})


def _base_row(run, figure, t_req):
    g, rec = run["groups"], run["rec"]
    return {"figure": figure, "re": g.get("re"), "ca": g.get("ca"), "eta": g.get("eta"),
            "nodes_across": run["lattice"].get("nodes_across"), "t_request": t_req,
            "exit_time": rec["exit_time"]}


def _suptitle(run, figure, what):
    g = run["groups"]
    ex = run["rec"]["exit_time"]
    return (f"Fig. {figure}: {what}, Re = {g.get('re'):g}, Ca = {g.get('ca'):g}, "
            f"eta = {g.get('eta', 0):g}, {run['lattice'].get('nodes_across')} nodes across 2l; "
            + (f"exit at t U/l = {ex:.2f}" if ex is not None else "the cell has not left by the run's end"))


def damage_figure(run, figure, times, png, dlim=1.0):
    """Fig. 9/10 (module docstring); returns the CSV rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    l, c0 = run["l"], run["centre"]
    frames = []
    for t in times:
        i = nearest_frame(run["mesh_t"], t, "membrane")
        pts, tri, d = read_mesh(run["run"], run["mesh_keys"][i])
        frames.append((t, i, (pts - c0) / l, tri, d))
    norm = Normalize(0.0, dlim)
    cmap = plt.get_cmap("turbo")
    boxes = [(p.min(axis=0), p.max(axis=0)) for _, _, p, _, _ in frames]
    lo, hi = _window(boxes, 0.12)
    s = run["rec"]["series"]
    fig, axes = plt.subplots(2, len(times), figsize=(3.4 * len(times) + 0.8, 6.6),
                             squeeze=False, constrained_layout=True)
    rows = []
    for k, (t_req, i, p, tri, d) in enumerate(frames):
        stats = damage_stats(p, tri, d)
        cen = volume_centroid(p, tri)
        label = f"$t_{k + 1}$: t U/l = {run['mesh_t'][i]:.3f} (step {int(run['mesh_time'][i])})"
        for row, (view, cols, names) in enumerate((("y", (0, 2), ("x / l", "z / l")),
                                                   ("x", (1, 2), ("y / l", "z / l")))):
            ax = axes[row, k]
            polys, idx = _view_polys(p, tri, view)
            fc = cmap(norm(d[idx]))
            ax.add_collection(PolyCollection(polys, facecolors=fc, edgecolors=fc, linewidths=0.3,
                                          antialiased=False))
            if view == "y":
                ax.plot(s["x_over_l"], s["z_over_l"], "-", color="tab:cyan", lw=1.2,
                        label="mass centre")
                ax.plot([cen[0]], [cen[2]], "+", color="tab:cyan", ms=8)
                _walls(ax)
            elif "y_over_l" in s and np.isfinite(s["y_over_l"]).any():
                ax.plot(s["y_over_l"], s["z_over_l"], "-", color="tab:cyan", lw=1.2)
                ax.plot([cen[1]], [cen[2]], "+", color="tab:cyan", ms=8)
            ax.set_xlim(lo[cols[0]], hi[cols[0]])
            ax.set_ylim(lo[cols[1]], hi[cols[1]])
            ax.set_aspect("equal")
            ax.set_xlabel(names[0])
            ax.set_ylabel(names[1])
            ax.set_title(f"({'ab'[row]}) " + label, fontsize=8.5)
            rows.append({**_base_row(run, figure, t_req), "panel": f"{'ab'[row]}{k + 1}",
                         "view": "from +y onto x-z" if view == "y" else "from +x onto y-z",
                         "t": run["mesh_t"][i], "frame": "membrane",
                         "step": int(run["mesh_time"][i]), "cx": cen[0], "cy": cen[1],
                         "cz": cen[2], **stats})
    axes[0, 0].legend(fontsize=7, loc="lower left")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes, shrink=0.8, label="membrane damage d")
    fig.suptitle(_suptitle(run, figure, "membrane damage") + "\n(a) seen from the y-axis "
                 "(line: the mass centre's trajectory), (b) seen from the x-axis (from +x)",
                 fontsize=9)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return rows


def _membrane_at(run, time):
    """Membrane nodes at ``time`` (steps), interpolated linearly between the frames around it
    (same triangles), with the steps used and the damage of the nearer frame."""
    mt, keys = run["mesh_time"], run["mesh_keys"]
    j = int(np.searchsorted(mt, time))
    if j < len(mt) and mt[j] == time:
        p, tri, d = read_mesh(run["run"], keys[j])
        return p, tri, d, f"{int(mt[j])}"
    lo, hi = max(0, min(j - 1, len(mt) - 1)), min(j, len(mt) - 1)
    p0, tri, d0 = read_mesh(run["run"], keys[lo])
    if hi == lo or mt[hi] == mt[lo]:
        return p0, tri, d0, f"{int(mt[lo])}"
    p1, tri1, d1 = read_mesh(run["run"], keys[hi])
    if not np.array_equal(tri, tri1):
        near = lo if time - mt[lo] <= mt[hi] - time else hi
        p, tri, d = read_mesh(run["run"], keys[near])
        return p, tri, d, f"{int(mt[near])}"
    w = float(np.clip((time - mt[lo]) / (mt[hi] - mt[lo]), 0.0, 1.0))
    return (1 - w) * p0 + w * p1, tri, (d0 if w <= 0.5 else d1), f"{int(mt[lo])}-{int(mt[hi])}"


def _plane(f, key, axis, at):
    """``(c, inside)`` on the plane ``x_axis = at`` (lattice node coordinates) from the stored
    ``(nz, ny, nx)`` arrays: c interpolated linearly between the two node planes around it,
    inside where both are inside (the one plane when ``at`` is on a node plane). Returned in (first, second) order of the remaining project
    axes (x, z) or (y, z), shape ``(n_first, n_second)``."""
    g = f["fields"][key]
    n = g["concentration"].shape[::-1][axis]
    i0 = int(np.clip(np.floor(at), 0, n - 1))
    i1 = min(i0 + 1, n - 1)
    w = float(np.clip(at - i0, 0.0, 1.0)) if i1 > i0 else 0.0
    sel = {0: lambda i: (slice(None), slice(None), i), 1: lambda i: (slice(None), i, slice(None))}
    c0, c1 = g["concentration"][sel[axis](i0)], g["concentration"][sel[axis](i1)]
    m0, m1 = g["inside"][sel[axis](i0)], g["inside"][sel[axis](i1)]
    if w < 1e-9 or w > 1.0 - 1e-9:  # on a node plane
        c, inside = (c0, m0 != 0) if w < 0.5 else (c1, m1 != 0)
    else:
        c, inside = (1 - w) * c0 + w * c1, (m0 != 0) & (m1 != 0)
    return c.T, inside.T  # stored (z, other): return (other, z)


def solute_figure(run, figure, times, png):
    """Fig. 11/12 (module docstring); returns the CSV rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    l, c0 = run["l"], run["centre"]
    panels = []
    with h5py.File(run["run"] / "transport.h5", "r") as f:
        for t_req in times:
            i = nearest_frame(run["field_t"], t_req, "solute")
            key, time = run["field_keys"][i], run["field_time"][i]
            pts, tri, d, msteps = _membrane_at(run, time)
            cen = volume_centroid(pts, tri)
            g = f["fields"][key]
            inside_all = g["inside"][...] != 0
            n_in = int(inside_all.sum())
            c_mean = float(g["concentration"][...][inside_all].mean()) if n_in else float("nan")
            for axname, first in (("y", "x"), ("x", "y")):
                axis = _AXIS[axname]
                c, inside = _plane(f, key, axis, cen[axis])
                segs = plane_section(pts, tri, axis, cen[axis])
                panels.append(dict(t_req=t_req, i=i, time=time, plane=axname, first=first,
                                   c=c, inside=inside, segs=segs, pts=pts, tri=tri, d=d,
                                   cen=cen, c_mean=c_mean, n_in=n_in, msteps=msteps))
    vals = [p["c"][p["inside"]] for p in panels if p["inside"].any()]
    vmax = max([float(v.max()) for v in vals] + [1e-12])
    norm = Normalize(0.0, vmax)
    cmap = plt.get_cmap("viridis")
    k_t = len(times)
    fig, axes = plt.subplots(2, k_t, figsize=(3.4 * k_t + 0.8, 6.6), squeeze=False,
                             constrained_layout=True)
    boxes = {"y": [], "x": []}
    for p in panels:
        q = (p["pts"] - c0) / l
        cols = (_AXIS[p["first"]], 2)
        boxes[p["plane"]].append((q.min(axis=0)[list(cols)], q.max(axis=0)[list(cols)]))
    win = {k: _window(v, 0.08) for k, v in boxes.items()}
    rows = []
    for n, p in enumerate(panels):
        k, row = divmod(n, 2)
        ax = axes[row, k]
        fa = _AXIS[p["first"]]
        c = np.ma.masked_array(p["c"], mask=~p["inside"])
        nf, nz = c.shape
        ext = [(-0.5 - c0[fa]) / l, (nf - 0.5 - c0[fa]) / l, (-0.5 - c0[2]) / l,
               (nz - 0.5 - c0[2]) / l]
        ax.imshow(c.T, origin="lower", extent=ext, cmap=cmap, norm=norm, interpolation="nearest")
        seg2 = (p["segs"][:, :, [fa, 2]] - c0[[fa, 2]]) / l
        ax.add_collection(LineCollection(seg2, colors="k", linewidths=0.9))
        lo, hi = win[p["plane"]]
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel(f"{p['first']} / l")
        ax.set_ylabel("z / l")
        t = run["field_t"][p["i"]]
        at = (p["cen"][_AXIS[p["plane"]]] - c0[_AXIS[p["plane"]]]) / l
        ax.set_title(f"({'ab'[row]}) $t_{k + 1}$: t U/l = {t:.3f} (step {int(p['time'])})\n"
                     f"plane {p['plane']} / l = {at:.3f}", fontsize=8.5)
        row_out = {**_base_row(run, figure, p["t_req"]), "panel": f"{'ab'[row]}{k + 1}",
                   "view": f"plane {p['plane']} through the centroid", "t": t,
                   "frame": "transport", "step": int(p["time"]), "plane": p["plane"],
                   "plane_at": at, "c_mean_inside": p["c_mean"], "inside_nodes": p["n_in"],
                   "membrane_steps": p["msteps"], **damage_stats(p["pts"], p["tri"], p["d"]),
                   **{f"c{a}": (p["cen"][j] - c0[j]) / l for j, a in enumerate("xyz")}}
        if p["inside"].any():
            cin = p["c"][p["inside"]]
            row_out.update(c_mean_plane=float(cin.mean()), c_max_plane=float(cin.max()))
            jf, jz = np.unravel_index(np.argmax(np.where(p["inside"], p["c"], -np.inf)),
                                      p["c"].shape)
            xyz = np.array(p["cen"], dtype=float)
            xyz[fa], xyz[2] = jf, jz
            half = 0.5 * np.ptp(p["pts"], axis=0)
            row_out.update(cmax_r1=(xyz[fa] - p["cen"][fa]) / half[fa],
                           cmax_r2=(xyz[2] - p["cen"][2]) / half[2])
            tc = p["pts"][p["tri"]].mean(axis=1)
            row_out["d_near_cmax"] = float(p["d"][np.argmin(((tc - xyz) ** 2).sum(axis=1))])
        rows.append(row_out)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes, shrink=0.8, label="solute concentration c / c_inflow")
    fig.suptitle(_suptitle(run, figure, "solute inside the cell") + "\n(a) the middle plane "
                 "normal to y, (b) the middle plane normal to x (line: the membrane)", fontsize=9)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return rows


def make_figure(run_dir, out, figure: int, times=None, dlim: float = 1.0):
    """Write ``figN.png`` and ``figN.csv`` into ``out``; returns the CSV rows.

    Raises
    ------
    CaseError
        An unknown figure, a missing file, or a time outside the run's frames (before
        anything is written).
    """
    if figure not in DAMAGE_FIGURES and figure not in SOLUTE_FIGURES:
        raise CaseError(f"--figure: {figure} is not one of 9, 10, 15 (damage), 11, 12 (solute)")
    if times is None:
        times = FIGURE_TIMES.get(figure, DEFAULT_TIMES)
    times = tuple(float(t) for t in times)
    if not times:
        raise CaseError("--times: no time given")
    solute = figure in SOLUTE_FIGURES
    run = load_run(run_dir, solute=solute)
    for t in times:  # every time checked before any file is written
        nearest_frame(run["field_t"] if solute else run["mesh_t"], t,
                      "solute" if solute else "membrane")
    expect = {**DAMAGE_FIGURES, **SOLUTE_FIGURES}[figure]
    if float(run["groups"].get("re", expect)) != expect:
        warnings.warn(f"Fig. {figure} is the study's Re = {expect:g}; this run has "
                      f"Re = {run['groups'].get('re')}", stacklevel=2)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tag = "" if solute or dlim == 1.0 else f"_d0-{dlim:g}"  # the CSV does not depend on it
    png, table = out / f"fig{figure}{tag}.png", out / f"fig{figure}.csv"
    rows = (solute_figure(run, figure, times, png) if solute
            else damage_figure(run, figure, times, png, dlim))
    write_csv(table, rows)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="a run folder (case.resolved.json, run.h5, membrane.h5, "
                               "transport.h5)")
    p.add_argument("--out", required=True, help="folder for figN.png and figN.csv")
    p.add_argument("--figure", type=int, required=True,
                   help="9, 10 or 15: damage maps; 11 or 12: solute in the middle planes")
    p.add_argument("--times", default=None,
                   help="t U/l of the columns, comma-separated (default: the study's t1-t3: "
                        "0.30, 0.61, 0.90; for Fig. 15 0.30, 0.77, 1.50)")
    p.add_argument("--dlim", type=float, default=1.0,
                   help="top of the damage colour bar (default 1; another value writes "
                        "figN_d0-DLIM.png)")
    args = p.parse_args(argv)
    try:
        times = (None if args.times is None
                 else [float(s) for s in args.times.split(",") if s.strip()])
    except ValueError:
        raise SystemExit(f"error: --times: {args.times!r} is not a comma-separated list of numbers")
    try:
        rows = make_figure(args.run, args.out, args.figure, times, args.dlim)
    except CaseError as e:
        raise SystemExit(f"error: {e}")
    for r in rows:
        if abs(r["t"] - r["t_request"]) > 0.05:
            print(f"note: panel {r['panel']}: nearest {r['frame']} frame at t U/l = {r['t']:.3f} "
                  f"for {r['t_request']:g}", file=sys.stderr)
    print(f"wrote {args.out}: fig{args.figure} PNG and CSV ({len(rows)} panels)")


if __name__ == "__main__":
    main()
