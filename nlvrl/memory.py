"""The memory budget: what a render will allocate, estimated and checked before it is.

Every large allocation of a render is estimated from the parameters that size it:

============================  ===============================================  ==================
Item                          Estimate                                         Parameter named
============================  ===============================================  ==================
camera samples                width × height × spp × :data:`SAMPLE_BYTES`      resolution, spp
                              (rays, differentials, sampler state, radiance:
                              the camera pass's per-sample buffers)
film                          width × height × channels × 4 bytes, twice       resolution
                              (the film's storage and the developed image)
layered index field           cells × :data:`LAYERED_CELL_BYTES`               ior_res
photon and VRL records        :meth:`~nlvrl.integrators.photons.PhotonTargets  the photon and
                              .memory_items`                                   VRL counts
light trees                   VRLs (or beams) × :data:`TREE_BYTES_PER_VRL`     vrl_count
============================  ===============================================  ==================

:func:`check` refuses a request whose items add up to more than the limit with a
:class:`MemoryBudgetError` that names the largest item's parameter and every
estimate, before anything is allocated. The limit is, in this order, the
``limit`` argument (an integrator's ``memory_limit`` property), the process's
limit (:func:`set_limit`, the command line's ``--memory-limit``), or the
memory this machine has available now (``MemAvailable`` of ``/proc/meminfo``;
the physical memory where that file is missing).

A film too large for the budget is refused, not rendered in tiles: the camera
pass is one wavefront (``nlvrl.integrators.common.camera_pass``) so that every
value reaches its kernels as an opaque variable, and tiles would need a
sensor crop per tile, which Mitsuba's sensors bake into their ray generation.
"""
import os

from nlvrl.params import read_float

SAMPLE_BYTES = 160           # per camera sample: pixel, position, ray with differentials, weight, sampler, radiance
FILM_COPIES = 2              # the film's storage and the developed image tensor
LAYERED_CELL_BYTES = 200     # per layered cell: values, run tables (float64 on the host, float32 on the device), temporaries
TREE_BYTES_PER_VRL = 1024    # two nodes per VRL, host build arrays and device records (nlvrl/tree/device.py)

_process_limit = None


class MemoryBudgetError(MemoryError, ValueError):
    """A request whose estimated memory exceeds the limit: bad input (a ValueError, exit
    status 2 on the command lines) as much as a MemoryError."""


def set_limit(nbytes):
    """The process's memory limit in bytes (None: the machine's available memory)."""
    global _process_limit
    if nbytes is not None and not nbytes > 0:
        raise ValueError(f"memory_limit: must be > 0 bytes, got {nbytes}")
    _process_limit = None if nbytes is None else float(nbytes)


def read_limit(props, key="memory_limit"):
    """A plugin's ``memory_limit`` property in bytes (> 0), or None when it is not given."""
    if key not in props:
        return None
    return read_float(props, key, None, minimum=0.0, exclusive_minimum=True)


def available_bytes():
    """``(bytes, where from)``: the memory this machine has available now."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "this machine's available memory (MemAvailable)"
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "this machine's physical memory"


def limit_bytes(limit=None):
    """``(bytes, where from)`` of the limit :func:`check` holds a request to."""
    if limit is not None:
        return float(limit), "memory_limit"
    if _process_limit is not None:
        return _process_limit, "the process's limit (--memory-limit)"
    return available_bytes()


def size_text(nbytes):
    """``nbytes`` in GiB (MiB below 0.1 GiB)."""
    return f"{nbytes / 2**30:.1f} GiB" if nbytes >= 0.1 * 2**30 else f"{nbytes / 2**20:.1f} MiB"


def film_items(width, height, spp, channels):
    """The camera pass's items: its per-sample buffers and the film."""
    samples = width * height * spp
    return [("resolution/spp", f"camera samples ({width}×{height} × {spp} spp)", samples * SAMPLE_BYTES),
            ("resolution", f"film ({width}×{height} × {channels} channels)", width * height * channels * 4 * FILM_COPIES)]


def check(items, limit=None, plugin=None):
    """Refuse ``items`` (``(parameter, what, bytes)`` triples) that add up to more than the
    limit (:func:`limit_bytes`) with a :class:`MemoryBudgetError` naming the largest one's
    parameter and every estimate; ``plugin`` prefixes the message."""
    items = [item for item in items if item[2] > 0]
    needed = sum(item[2] for item in items)
    allowed, source = limit_bytes(limit)
    if needed <= allowed:
        return
    parameter = max(items, key=lambda item: item[2])[0]
    parts = "; ".join(f"{what}: {size_text(nbytes)}" for _, what, nbytes in items)
    prefix = f"{plugin}: " if plugin else ""
    raise MemoryBudgetError(f"{prefix}{parameter}: the request would need about {size_text(needed)} ({parts}), "
                            f"more than {size_text(allowed)}, {source}; reduce {parameter}, or set "
                            "memory_limit (--memory-limit) if the machine has more")
