"""Population storage: one 3-D array per direction, each with a one-node halo, and plane starts
staggered by 64 bytes.

Why (measured with D3Q19 and D3Q7 test kernels on a 2-core AVX-512 machine): separate arrays let LLVM prove the
streams do not alias, so the inner (z) loop vectorises; plane sizes that are multiples of 4 KiB put
all streams in the same cache sets, which a 64-byte offset per plane avoids.
"""

from __future__ import annotations

import numpy as np

__all__ = ["allocate_planes"]

_ALIGN = 64


def allocate_planes(shape, q: int, dtype, stagger: int = 0) -> tuple[np.ndarray, ...]:
    """Allocate ``q`` zeroed halo planes of shape ``(nx + 2, ny + 2, nz + 2)`` in one buffer.

    Parameters
    ----------
    shape : tuple of int
        Interior lattice shape (nx, ny, nz).
    q : int
        Number of planes.
    dtype : numpy dtype
        float64 or float32.
    stagger : int
        Extra offset of the first plane, in units of 64 bytes (to stagger a second buffer).

    Returns
    -------
    tuple of ndarray
        C-contiguous views; interior node (i, j, k) is element ``[i + 1, j + 1, k + 1]``.
    """
    dtype = np.dtype(dtype)
    nx, ny, nz = (int(n) for n in shape)
    hshape = (nx + 2, ny + 2, nz + 2)
    size = hshape[0] * hshape[1] * hshape[2]
    pad = _ALIGN // dtype.itemsize
    stride = size + pad
    raw = np.zeros(q * stride + (stagger + 2) * pad, dtype=dtype)
    first = (-raw.ctypes.data % _ALIGN) // dtype.itemsize + stagger * pad
    return tuple(raw[first + p * stride: first + p * stride + size].reshape(hshape) for p in range(q))
