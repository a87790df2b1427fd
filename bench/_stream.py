"""STREAM-like memory bandwidth measured with numba in the benchmark's own process, and the
machine description every result file carries.

Every benchmark divides its throughput by the ceiling of its own access pattern, derived from
these figures, measured in the same run and with the same thread count:

* in place (``inplace_GBs``): ``a[i] = s * a[i]``, a read-modify-write of one array, 2 x itemsize
  bytes per element, no write-allocate -- the pattern of the AA (in-place) flow kernels;
* two arrays (``triad_GBs_with_write_allocate``): ``a[i] = b[i] + s * c[i]`` counting the read of
  the destination line an ordinary store costs (numba and lbmpy emit ordinary stores), 4 x
  itemsize bytes per element -- the pattern of the kernels that read one population array and
  write another (the transport's pull step, lbmpy's stream-collide).

STREAM's convention is kept: the best of the repeats, since a busy neighbour on a shared machine
only ever slows a run down (a kernel figure above its ceiling therefore means the ceiling is
wrong: too few threads, an array that fits in cache, or a pattern that pays traffic the kernel
does not).
"""

import os
import platform
import time

import numba
import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def _copy(a, b):
    for i in prange(a.shape[0]):
        b[i] = a[i]


@njit(parallel=True, cache=True)
def _triad(a, b, c, s):
    for i in prange(a.shape[0]):
        a[i] = b[i] + s * c[i]


@njit(parallel=True, cache=True)
def _inplace(a, s):
    for i in prange(a.shape[0]):
        a[i] = s * a[i]


def times(fn, repeats):
    """Wall times of ``repeats`` calls of ``fn``."""
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return ts


def bandwidth(n, threads, repeats, dtype=np.float64):
    """Copy, triad and in-place bandwidth in GB/s (1e9 B/s) over arrays of ``n`` elements.

    ``*_with_write_allocate`` counts the read of the destination line that an ordinary store
    costs (what a two-array lattice-Boltzmann kernel pays); ``inplace_GBs`` is the rate of a
    read-modify-write of one array (what the in-place AA kernels pay). ``threads`` in the result
    is :func:`numba.get_num_threads` while the kernels ran.
    """
    numba.set_num_threads(threads)
    ran = numba.get_num_threads()
    a = np.ones(n, dtype)
    b = np.ones(n, dtype)
    c = np.ones(n, dtype)
    _copy(a, b), _triad(a, b, c, 0.5), _inplace(a, 1.0)
    # copy_GBs* are informative only: LLVM may turn the copy loop into memcpy, whose
    # non-temporal stores skip the write-allocate; the ceilings use triad and in place
    t_copy = min(times(lambda: _copy(a, b), repeats))
    t_triad = min(times(lambda: _triad(a, b, c, 0.5), repeats))
    t_in = min(times(lambda: _inplace(a, 1.0), repeats))
    gb = n * np.dtype(dtype).itemsize / 1e9
    return {"threads": ran, "n": n, "bytes_per_array": n * np.dtype(dtype).itemsize,
            "dtype": np.dtype(dtype).name,
            "copy_GBs": 2 * gb / t_copy, "copy_GBs_with_write_allocate": 3 * gb / t_copy,
            "triad_GBs": 3 * gb / t_triad, "triad_GBs_with_write_allocate": 4 * gb / t_triad,
            "inplace_GBs": 2 * gb / t_in}


# ----------------------------------------------------------------------------- the kernels' own patterns
# The same streams as the lattice-Boltzmann kernels (one array per population plane, passed as
# separate arguments as the kernels do so that LLVM vectorises), with trivial arithmetic: a
# kernel's ceiling in MLUPS is then the plane length over the time of one pass (a scaled copy,
# not a plain one, which LLVM may turn into memcpy with non-temporal stores: no write-allocate). More concurrent
# streams can reach a higher bandwidth than STREAM's one or three (more hardware prefetch
# streams in flight), so these bound a kernel more tightly from above than the one-array figures.
@njit(parallel=True, cache=True)
def _inplace19(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17,
               a18, s):
    for i in prange(a0.shape[0]):
        a0[i] = s * a0[i]
        a1[i] = s * a1[i]
        a2[i] = s * a2[i]
        a3[i] = s * a3[i]
        a4[i] = s * a4[i]
        a5[i] = s * a5[i]
        a6[i] = s * a6[i]
        a7[i] = s * a7[i]
        a8[i] = s * a8[i]
        a9[i] = s * a9[i]
        a10[i] = s * a10[i]
        a11[i] = s * a11[i]
        a12[i] = s * a12[i]
        a13[i] = s * a13[i]
        a14[i] = s * a14[i]
        a15[i] = s * a15[i]
        a16[i] = s * a16[i]
        a17[i] = s * a17[i]
        a18[i] = s * a18[i]


@njit(parallel=True, cache=True)
def _copy19(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18,
            b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12, b13, b14, b15, b16, b17, b18, s):
    for i in prange(a0.shape[0]):
        b0[i] = s * a0[i]
        b1[i] = s * a1[i]
        b2[i] = s * a2[i]
        b3[i] = s * a3[i]
        b4[i] = s * a4[i]
        b5[i] = s * a5[i]
        b6[i] = s * a6[i]
        b7[i] = s * a7[i]
        b8[i] = s * a8[i]
        b9[i] = s * a9[i]
        b10[i] = s * a10[i]
        b11[i] = s * a11[i]
        b12[i] = s * a12[i]
        b13[i] = s * a13[i]
        b14[i] = s * a14[i]
        b15[i] = s * a15[i]
        b16[i] = s * a16[i]
        b17[i] = s * a17[i]
        b18[i] = s * a18[i]


@njit(parallel=True, cache=True)
def _pull7(f0, f1, f2, f3, f4, f5, f6, g0, g1, g2, g3, g4, g5, g6, ux, uy, uz, tau, s):
    for i in prange(f0.shape[0]):
        w = s * (ux[i] + uy[i] + uz[i] + tau[i])
        g0[i] = f0[i] + w
        g1[i] = f1[i] + w
        g2[i] = f2[i] + w
        g3[i] = f3[i] + w
        g4[i] = f4[i] + w
        g5[i] = f5[i] + w
        g6[i] = f6[i] + w


@njit(parallel=True, cache=True)
def _pull7_mask(f0, f1, f2, f3, f4, f5, f6, g0, g1, g2, g3, g4, g5, g6, ux, uy, uz, tau, mask, s):
    for i in prange(f0.shape[0]):
        w = s * (ux[i] + uy[i] + uz[i] + tau[i]) * mask[i]
        g0[i] = f0[i] + w
        g1[i] = f1[i] + w
        g2[i] = f2[i] + w
        g3[i] = f3[i] + w
        g4[i] = f4[i] + w
        g5[i] = f5[i] + w
        g6[i] = f6[i] + w

def planes(count, m, dtype):
    """``count`` arrays of ``m`` elements in one allocation, their starts staggered by 64 bytes
    (planes whose size is a multiple of 4 KiB would otherwise map to the same cache sets, as the
    solvers' padded planes avoid)."""
    step = 64 // np.dtype(dtype).itemsize
    buf = np.ones(count * (m + step), dtype)
    return [buf[q * (m + step):q * (m + step) + m] for q in range(count)]


class Pattern:
    """One of the kernels' access patterns over planes of ``m`` nodes, ready to time:
    ``inplace19`` the D3Q19 AA kernel (19 planes read and written in place, 2 x 19 x itemsize B
    per node), ``copy19`` a D3Q19 two-buffer kernel (19 planes read, 19 others written with
    ordinary stores: 3 x 19 x itemsize B counting write-allocate), ``pull7`` the D3Q7 two-buffer
    step (7 + 4 planes read, 7 written: 25 x itemsize B), ``pull7_mask`` the same plus a uint8
    mask (the hybrid kernel). :meth:`mlups` times ``passes`` passes in a row with the calling
    thread's numba thread count, the two-buffer patterns swapping their read and written planes
    after each pass as a two-buffer step does: a kernel timed over ``steps`` steps of a working
    set that fits in the last-level cache finds it there from its second step on, and so must
    its ceiling (one pass after other kernels have evicted the planes reads them from memory:
    a ceiling below the kernels it bounds)."""

    def __init__(self, name, m, dtype):
        item = np.dtype(dtype).itemsize
        self.name, self.m = name, m
        if name == "inplace19":
            kernel, a = _inplace19, planes(19, m, dtype)
            self.args = [(*a, 1.0)]
            self.bytes_per_node = 2 * 19 * item
        elif name == "copy19":
            kernel, a = _copy19, planes(38, m, dtype)
            self.args = [(*a, 1.0), (*a[19:], *a[:19], 1.0)]
            self.bytes_per_node = 3 * 19 * item
        elif name in ("pull7", "pull7_mask"):
            a = planes(18, m, dtype)
            f, g, rest = a[:7], a[7:14], a[14:]
            tail = (np.ones(m, np.uint8), 0.0) if name == "pull7_mask" else (0.0,)
            kernel = _pull7_mask if name == "pull7_mask" else _pull7
            self.args = [(*f, *g, *rest, *tail), (*g, *f, *rest, *tail)]
            self.bytes_per_node = 25 * item + (name == "pull7_mask")
        else:
            raise ValueError(name)
        self._kernel = kernel
        for args in self.args:
            kernel(*args)

    def mlups(self, passes=1):
        """MLUPS of ``passes`` passes in a row (node updates over their total time)."""
        kernel, args, n = self._kernel, self.args, len(self.args)
        t0 = time.perf_counter()
        for q in range(passes):
            kernel(*args[q % n])
        return passes * self.m / (time.perf_counter() - t0) / 1e6


def pattern_ceilings(m, threads, repeats, dtype, patterns=("inplace19", "copy19")):
    """Best-of-``repeats`` MLUPS (and GB/s) of the :class:`Pattern` s named in ``patterns``."""
    numba.set_num_threads(threads)
    out = {"threads": numba.get_num_threads(), "nodes": m, "dtype": np.dtype(dtype).name}
    for name in patterns:
        p = Pattern(name, m, dtype)
        best = max(p.mlups() for _ in range(repeats))
        out[f"{name}_mlups"] = best
        out[f"{name}_GBs"] = best * 1e6 * p.bytes_per_node / 1e9
        del p
    return out


def best_of(*runs):
    """Per-figure maximum of several results of one measurement (``*_GBs``, ``*_mlups`` and
    ``*_write_allocate`` keys), e.g. one taken before and one after a benchmark's kernels."""
    out = dict(runs[0])
    for r in runs[1:]:
        for k, v in r.items():
            if k.endswith(("_GBs", "_mlups", "_write_allocate")):
                out[k] = max(out[k], v)
    return out


def cpu_model():
    """The processor's model name (``/proc/cpuinfo``, else py-cpuinfo, else ``platform``)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    try:
        import cpuinfo

        return cpuinfo.get_cpu_info().get("brand_raw") or platform.processor()
    except ImportError:
        return platform.processor()


def busy_cores(seconds=1.0):
    """Cores that other processes kept busy over ``seconds`` (``/proc/stat``; the caller sleeps
    meanwhile), None where it cannot be read. Unlike the load average, which trails by
    minutes (a run that ended a minute ago still counts in it), this is the load at the call."""
    def read():
        with open("/proc/stat") as fh:
            v = [int(x) for x in fh.readline().split()[1:9]]
        return sum(v), v[3] + v[4]  # all jiffies; idle + iowait

    try:
        t0, i0 = read()
        time.sleep(seconds)
        t1, i1 = read()
    except (OSError, ValueError):
        return None
    total = t1 - t0
    return (os.cpu_count() or 1) * (1.0 - (i1 - i0) / total) if total > 0 else None


def load_note(info, limit=0.25):
    """The note a result file carries when other processes kept more than ``limit`` cores busy
    at the start (``info["busy_cores"]``, :func:`machine`), else None."""
    busy = info.get("busy_cores")
    if busy is None or busy <= limit:
        return None
    return (f"measured while other processes kept {busy:.1f} of {info['cpus']} cores busy at "
            "the start: re-measure on a quiet machine before quoting absolute figures")


def machine():
    """What the figures were measured on: CPU model, family/model/stepping, vector extensions,
    last-level cache, cores, numba's thread count, the load average at the call and the cores
    other processes kept busy just before it (:func:`busy_cores`; the machine may be shared)."""
    info = {"cpu_model": cpu_model(), "cpus": os.cpu_count(), "platform": platform.platform(),
            "numba": numba.__version__, "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "numpy": np.__version__}
    fields = {}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if not line.strip():
                    break
                k, _, v = line.partition(":")
                fields[k.strip()] = v.strip()
    except OSError:
        pass
    for key in ("vendor_id", "cpu family", "model", "stepping"):
        if key in fields:
            info[key.replace(" ", "_")] = fields[key]
    flags = set(fields.get("flags", "").split())
    info["simd"] = [f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl")
                    if f in flags]
    try:
        base = "/sys/devices/system/cpu/cpu0/cache"
        caches = {}
        for idx in sorted(os.listdir(base)):
            if idx.startswith("index"):
                with open(f"{base}/{idx}/level") as a, open(f"{base}/{idx}/type") as b, \
                        open(f"{base}/{idx}/size") as c:
                    caches[f"L{a.read().strip()}{b.read().strip()[0].lower()}"] = c.read().strip()
        info["caches"] = caches
    except OSError:
        pass
    info["load_average"] = list(os.getloadavg())
    info["busy_cores"] = busy_cores()
    return info


class ThreadProbe:
    """Records the numba thread count that a solver's step actually runs with.

    The solvers enter ``runtime.numba_env.numba_threads(n)`` around their kernels; this wraps
    that name in the given solver modules and records :func:`numba.get_num_threads` inside it,
    so a benchmark row's ``threads`` is what ran, not what was asked for. :meth:`take` returns
    (and clears) the counts seen since the last call.
    """

    def __init__(self, *modules):
        from contextlib import contextmanager

        self._seen = []
        self._patched = []
        for m in modules:
            orig = getattr(m, "numba_threads", None)
            if orig is None:
                continue
            self._patched.append((m, orig))

            @contextmanager
            def wrapped(n, _orig=orig):
                with _orig(n):
                    self._seen.append(numba.get_num_threads())
                    yield

            m.numba_threads = wrapped

    def take(self):
        seen = sorted(set(self._seen))
        self._seen.clear()
        return seen

    def close(self):
        """Put the wrapped modules' own ``numba_threads`` back."""
        for m, orig in self._patched:
            m.numba_threads = orig
        self._patched.clear()


def geomean(xs):
    """Geometric mean of positive numbers (None for an empty list)."""
    xs = [float(x) for x in xs]
    return float(np.exp(np.mean(np.log(xs)))) if xs else None
