"""The centred cell in the cross-slot at Re 0.4 against Ca (docs/validation/crossslot_cell.md).

    NUMBA_NUM_THREADS=1 .venv/bin/python docs/validation/crossslot_cell.py --ca 0.1 0.2 0.4

Runs the case of tests/validation/test_crossslot_cell.py (cases/paper/re0.4.toml at
``--nodes-across`` nodes, centred cell, flow and membrane only) to ``t U / l = --t-end`` for
each Ca, and writes crossslot_cell.csv (per Ca and diagnostics row: t U/l, the centroid minus
the stagnation point in l, D_XZ, the volume change), crossslot_cell.png (D_XZ, x, y and z of
the centroid against t U/l) and crossslot_cell.json (the figures of
``test_crossslot_cell.summarise`` per Ca, and the run's settings). ``--membrane-magic 0.1875
--tag _uniform_lambda`` runs the same with one TRT Lambda everywhere.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _lib():
    path = HERE.parents[1] / "tests" / "validation" / "test_crossslot_cell.py"
    spec = importlib.util.spec_from_file_location("crossslot_cell_lib", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _plot(runs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for ca, r in runs.items():
        t = r["t"]
        ax[0, 0].plot(t, r["D_xz"], label=f"Ca = {ca:g}")
        ax[0, 1].plot(t, r["x"])
        ax[1, 0].plot(t, r["y"])
        ax[1, 1].semilogy(t, abs(r["z"]) + 1e-16)
    ax[0, 0].set_ylabel("D_XZ")
    ax[0, 0].legend()
    ax[0, 1].set_ylabel("(x - x_c) / l")
    ax[1, 0].set_ylabel("(y - y_c) / l")
    ax[1, 1].set_ylabel("|z - z_c| / l")
    for a in ax[1]:
        a.set_xlabel("t U / l")
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle("centred cell in the cross-slot, Re 0.4, lambda_mu 0.5, a/l 0.4")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ca", type=float, nargs="+", default=[0.1, 0.2, 0.4])
    p.add_argument("--nodes-across", type=int, default=16)
    p.add_argument("--t-end", type=float, default=2.0)
    p.add_argument("--membrane-magic", type=float, default=None,
                   help="flow.membrane_magic (TRT Lambda around the membrane); default: the "
                        "scene's; the wall value 0.1875 makes Lambda uniform")
    p.add_argument("--tag", default="", help="suffix of the output files")
    args = p.parse_args(argv)
    lib = _lib()
    runs, figures = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for ca in args.ca:
            t0 = time.perf_counter()
            data = lib.crossslot_cell_case(ca, nodes_across=args.nodes_across, t_end=args.t_end,
                                           background_dir=Path(tmp) / "flow-cache")
            if args.membrane_magic is not None:
                data["flow"]["membrane_magic"] = args.membrane_magic
            r = lib.run_cell(data, Path(tmp) / f"ca{ca:g}")
            runs[ca] = r
            figures[f"{ca:g}"] = {**lib.summarise(r), "wall_s": time.perf_counter() - t0}
            print(f"Ca {ca:g}: {json.dumps(figures[f'{ca:g}'])}", flush=True)
    stem = HERE / f"crossslot_cell{args.tag}"
    with open(stem.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["ca", "step", "t_U_over_l", "x_over_l", "y_over_l", "z_over_l", "D_xz",
                    "volume_change"])
        for ca, r in runs.items():
            keep = range(len(r["time"]))
            for i in keep:
                w.writerow([f"{ca:g}", int(r["time"][i]), f"{r['t'][i]:.6f}",
                            f"{r['x'][i]:.8e}", f"{r['y'][i]:.8e}", f"{r['z'][i]:.8e}",
                            f"{r['D_xz'][i]:.6f}", f"{r['volume_change'][i]:.6e}"])
    _plot(runs, stem.with_suffix(".png"))
    lat = next(iter(runs.values()))["lattice"]
    settings = {"case": "cases/paper/re0.4.toml", "nodes_across": args.nodes_across,
                "t_end": args.t_end, "membrane_magic": args.membrane_magic,
                "offset": 0.0, "damage": False, "transport": False,
                "lattice": {k: lat[k] for k in ("shape", "u_mean", "tau_out", "tau_in", "radius",
                                                "refinement", "membrane_nodes", "mean_edge",
                                                "steps_per_t", "t0_step", "steps")}}
    stem.with_suffix(".json").write_text(json.dumps({"settings": settings, "figures": figures},
                                                    indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
