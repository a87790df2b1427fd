"""Bulk kernels of the sparse (fluid-node list) flow storage, generated from the dense ones
by :mod:`._generate` when first needed (one module per variant in the ignored build area,
``build/generated/flow_lbm/sparse_kernels/`` in a source checkout, see
:mod:`flow_lbm.kernels._loader`); nothing generated is committed. The boundary fills are the
dense solver's own (:mod:`flow_lbm.kernels._aux`), which address populations by a flat index
already."""

from ..kernels._loader import load_kernel

_LOADED = {}


def sparse_bulk_kernel(parity, collision, force, tau, dtype, velocity=False):
    """The kernel for ('even'|'odd', 'bgk'|'trt', 'none'|'uniform'|'field'|'fieldlam',
    'scalar'|'field', 'f64'|'f32'), with the velocity-output arguments when ``velocity``,
    generated, written to the build area and imported on the first call for the variant,
    memoised afterwards.

    Arguments of the returned kernel, in order::

        f0, ..., f18            populations, 1-D rows of storage slots (dtype of the variant)
        runs                    uint64 (R, 3): first slot, length, dense index of the first node
        offs                    uint64 (R, 19): slot of x + c_q is n + offs[r, q] in run r (two's
                                complement when negative; SparseFlowSolver.runs / .offsets)
        fx, fy, fz              force field (modes 'field', 'fieldlam'), flat dense (nx*ny*nz)
        taufld                  relaxation time per node (tau 'field'), flat dense
        nr                      number of runs R
        wa, wb, magic           omega+ and omega- (tau 'scalar'; BGK: wb unused), the magic
                                parameter (TRT, tau 'field': omega- from it and taufld)
        Fx, Fy, Fz              uniform body force (modes 'uniform', 'field', 'fieldlam')
        wc, fmagic, lreg        'fieldlam' only (TRT): omega- (tau 'scalar') and magic parameter
                                (tau 'field') of the nodes with lreg != 0; lreg uint8, flat dense
                                (FlowSolver.magic_region raveled), read at the node's dense index
        uo0, uo1, uo2           ``velocity`` only: float64 flat dense (nx*ny*nz) velocity of the
                                collision, written at every fluid node (solid nodes untouched)

    Scalars in the variant's dtype (``np.float32(x)`` for 'f32'), as the dense kernel takes them.

    Unused field arguments take any 1-D array of the dtype (e.g. length 1). These are the
    dense kernel's arguments (:func:`flow_lbm.kernels.bulk_kernel`) with ``mask, ..., nx,
    ny, nz, ..., zfill`` replaced by ``runs, offs, ..., nr``: every stored node is fluid and
    periodic neighbours are wrapped in ``offs``.

    Raises
    ------
    KeyError
        For a combination the generator does not know (e.g. BGK with ``'fieldlam'``).
    """
    key = (parity, collision, force, tau, dtype, bool(velocity))
    kernel = _LOADED.get(key)
    if kernel is None:
        # here, not at the top: `python -m flow_lbm.sparse_kernels._generate` must not find itself imported
        from . import _generate

        if key not in _generate.variants():
            raise KeyError(f"no generated sparse bulk kernel for {key}")
        name, text = _generate.module_source(*key)
        kernel = _LOADED[key] = load_kernel(__name__, _generate.GROUP, name, text)
    return kernel


__all__ = ["sparse_bulk_kernel"]
