"""Image files: float32 OpenEXR with a JSON metadata record, and tone-mapped
8-bit sRGB PNG previews.

Every image nlvrl writes goes through :func:`save_render` (or the two writers
it calls), so every result on disk carries the settings that made it:

>>> img = mi.render(scene, spp=64)
>>> exr, png = save_render("results/cornell_vrl", img, {"integrator": "nlvrl_vrl", "spp": 64})
>>> image, metadata = read_exr(exr)

Images are ``mi.TensorXf`` (what ``mi.render`` returns, any variant) or numpy
arrays of shape H×W, H×W×1 (grey), H×W×3 (RGB) or H×W×4 (RGBA). An nlvrl
image never holds NaN or Inf: the writers refuse them, since a non-finite
pixel means an estimator bug that must not hide in a result file. This module
imports no Mitsuba, so scripts that only read results need no variant.
"""
import contextlib
import errno
import json
import os
import pathlib

import numpy as np
import OpenEXR

# EXR channel groups by channel count; the OpenEXR package splits "RGB" into
# the standard R, G, B channels on writing and groups them again on reading.
CHANNEL_GROUPS = {1: "Y", 3: "RGB", 4: "RGBA"}
# The header attribute that holds the metadata record as JSON.
METADATA_ATTRIBUTE = "nlvrl"


def as_image(image):
    """An image as an owned float32 numpy array of shape H×W×C, C in {1, 3, 4}.

    Parameters
    ----------
    image : mi.TensorXf, Dr.Jit tensor or numpy array
        H×W (taken as grey), H×W×1, H×W×3 or H×W×4 values.

    Raises ValueError for any other shape, an empty image, or non-finite
    values (the message says how many pixels hold them).
    """
    # An owned copy: numpy views of Dr.Jit memory change when the tensor does.
    array = np.array(image, dtype=np.float32, copy=True)
    if array.ndim == 2:
        array = array[:, :, np.newaxis]
    if array.ndim != 3 or array.shape[2] not in CHANNEL_GROUPS or 0 in array.shape:
        raise ValueError(f"nlvrl: an image must be H×W×C with C in {sorted(CHANNEL_GROUPS)} "
                         f"(or H×W), got shape {array.shape}")
    bad_pixels = int(np.count_nonzero(~np.isfinite(array).all(axis=2)))
    if bad_pixels:
        height, width = array.shape[:2]
        raise ValueError(f"nlvrl: image has {bad_pixels} of {height * width} pixels with NaN or "
                         "Inf values; an nlvrl image must be finite")
    return array


def prepare_output_path(path):
    """Check that a file can be written at ``path``, creating missing parent
    folders; return it as a ``pathlib.Path``.

    Raises an OSError subclass naming the path when the parent cannot be
    created (NotADirectoryError, FileExistsError, PermissionError), the path
    is a folder (IsADirectoryError) or the folder is not writable
    (PermissionError). Called before long renders so they do not fail at the end.
    """
    path = pathlib.Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OSError(error.errno, f"nlvrl: cannot create the folder for output {str(path)!r} "
                      f"({error.strerror})", str(path.parent)) from error
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "nlvrl: output path is a folder, not a file", str(path))
    if not os.access(path.parent, os.W_OK):
        raise PermissionError(errno.EACCES, "nlvrl: output folder is not writable", str(path.parent))
    return path


@contextlib.contextmanager
def _atomic_file(path):
    """Yield a temporary name beside ``path`` and move it onto ``path`` on
    success, so readers never see a half-written result file."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        yield temporary
        os.replace(temporary, path)
    except Exception as error:
        temporary.unlink(missing_ok=True)
        if isinstance(error, OSError):
            raise
        # OpenEXR and Pillow report I/O failures as RuntimeError and friends.
        raise OSError(f"nlvrl: cannot write {str(path)!r}: {error}") from error


def _metadata_json(metadata):
    if metadata is None:
        return "{}"
    if not isinstance(metadata, dict):
        raise ValueError(f"nlvrl: metadata must be a dict, got {type(metadata).__name__}")
    try:
        # Strict JSON (no NaN/Infinity) so any JSON reader can parse the record.
        return json.dumps(metadata, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"nlvrl: metadata must be JSON-serialisable with finite numbers: {error}") from error


def write_exr(path, image, metadata=None):
    """Write an image as a float32 OpenEXR file (ZIP, lossless) with metadata.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; missing parent folders are created.
    image : mi.TensorXf or numpy array
        H×W×C image, see :func:`as_image`; stored as Y, RGB or RGBA channels.
    metadata : dict, optional
        Any JSON-serialisable record (integrator name and parameters, spp,
        seed, timings, ...), stored as JSON in the header attribute ``nlvrl``.

    Returns the path written. :func:`read_exr` gives back float32 data equal
    bit for bit, and ``json.loads(json.dumps(metadata))`` (tuples become
    lists). Raises ValueError for a bad image or metadata, an OSError
    subclass naming the path when it cannot be written.
    """
    array = as_image(image)
    record = _metadata_json(metadata)
    path = prepare_output_path(path)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              METADATA_ATTRIBUTE: record}
    group = CHANNEL_GROUPS[array.shape[2]]
    pixels = np.ascontiguousarray(array[:, :, 0] if group == "Y" else array)
    with _atomic_file(path) as temporary:
        OpenEXR.File(header, {group: pixels}).write(str(temporary))
    return path


def read_exr(path):
    """Read an OpenEXR file's Y, RGB or RGBA channels and its nlvrl metadata.

    Parameters
    ----------
    path : str or os.PathLike
        An EXR file, written by :func:`write_exr` or any other tool.

    Returns ``(image, metadata)``: a float32 H×W×C numpy array and the
    metadata dict (empty when the file has none). Raises FileNotFoundError,
    OSError for an unreadable file, ValueError when it has no Y/RGB/RGBA
    channels or a corrupt metadata record.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(errno.ENOENT, "nlvrl: no such EXR file", str(path))
    try:
        with OpenEXR.File(str(path)) as exr:
            # Copied out here: leaving the context clears the header's dict.
            record = exr.header().get(METADATA_ATTRIBUTE, "{}")
            channels = {name: np.array(channel.pixels, dtype=np.float32)
                        for name, channel in exr.channels().items()}
    except RuntimeError as error:
        raise OSError(f"nlvrl: cannot read {str(path)!r} as OpenEXR: {error}") from error
    group = next((g for g in ("RGBA", "RGB", "Y") if g in channels), None)
    if group is None:
        raise ValueError(f"nlvrl: {str(path)!r} has no Y, RGB or RGBA channels "
                         f"(it has {', '.join(sorted(channels))})")
    image = channels[group]
    if image.ndim == 2:
        image = image[:, :, np.newaxis]
    try:
        metadata = json.loads(record)
    except json.JSONDecodeError as error:
        raise ValueError(f"nlvrl: corrupt metadata in {str(path)!r}: {error}") from error
    return image, metadata


def tonemap_srgb(image, exposure=0.0):
    """8-bit sRGB values of a linear image: scale by 2^exposure, apply the
    sRGB transfer function (colour-science's ``cctf_encoding``), clip to
    [0, 1] and round to 0..255. Alpha is kept linear.

    Parameters
    ----------
    image : mi.TensorXf or numpy array
        Linear H×W×C image, see :func:`as_image`.
    exposure : float
        Exposure in stops.

    Returns a uint8 H×W×C numpy array.
    """
    import colour  # slow to import (~1.5 s); only PNG writing needs it

    array = as_image(image).astype(np.float64)
    colour_channels = min(array.shape[2], 3)
    encoded = array.copy()
    encoded[:, :, :colour_channels] = colour.cctf_encoding(array[:, :, :colour_channels] * 2.0 ** exposure,
                                                           function="sRGB")
    return np.round(np.clip(encoded, 0.0, 1.0) * 255.0).astype(np.uint8)


def write_png(path, image, exposure=0.0):
    """Write a tone-mapped 8-bit sRGB PNG preview (see :func:`tonemap_srgb`).

    Parameters
    ----------
    path : str or os.PathLike
        Output file; missing parent folders are created.
    image : mi.TensorXf or numpy array
        Linear H×W×C image, see :func:`as_image`.
    exposure : float
        Exposure in stops applied before the transfer function.

    Returns the path written. Raises like :func:`write_exr`.
    """
    from matplotlib import image as mpl_image

    pixels = tonemap_srgb(image, exposure)
    if pixels.shape[2] == 1:
        # imsave would apply a colour map to a 2-D array.
        pixels = np.repeat(pixels, 3, axis=2)
    path = prepare_output_path(path)
    with _atomic_file(path) as temporary:
        mpl_image.imsave(temporary, pixels, format="png")
    return path


def save_render(stem, image, metadata=None, exposure=0.0):
    """Write ``stem.exr`` (data and metadata) and ``stem.png`` (preview).

    Parameters
    ----------
    stem : str or os.PathLike
        Output path without extension (``results/laser_vrl``).
    image : mi.TensorXf or numpy array
        H×W×C image, see :func:`as_image`.
    metadata : dict, optional
        JSON-serialisable record stored in the EXR header.
    exposure : float
        Exposure in stops for the PNG only.

    Returns ``(exr_path, png_path)``. Validates the image and metadata before
    writing either file.
    """
    array = as_image(image)
    _metadata_json(metadata)
    stem = os.fspath(stem)
    # Appended, not with_suffix: a stem like "run.v2" keeps its dot.
    exr_path = write_exr(stem + ".exr", array, metadata)
    png_path = write_png(stem + ".png", array, exposure)
    return exr_path, png_path


def save_panels(path, images, titles, columns=None, panel_width=3.0, exposure=0.0):
    """Save images side by side in a grid of titled panels (tone-mapped as
    :func:`tonemap_srgb`), e.g. the comparison figures under docs/."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    columns = columns or len(images)
    rows = (len(images) + columns - 1) // columns
    aspect = images[0].shape[0] / images[0].shape[1]
    fig, axes = plt.subplots(rows, columns, squeeze=False,
                             figsize=(panel_width * columns, panel_width * aspect * rows + 0.6 * rows))
    for ax, image, title in zip(axes.ravel(), images, titles):
        ax.imshow(tonemap_srgb(image, exposure), interpolation="nearest")
        ax.set_title(title, fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes.ravel()[len(images):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
