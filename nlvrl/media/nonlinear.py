"""The ``nlvrl_nonlinear`` medium: homogeneous σ, spatially varying refractive index.

Parameters
----------
=================  =========  =========  ================================================
Name               Type       Default    Meaning
=================  =========  =========  ================================================
sigma_t            float      1.0        extinction coefficient σt (per unit, before scale)
albedo             float      0.8        single-scattering albedo σs/σt, in [0, 1]
scale              float      1.0        multiplies σt (the thesis writes 0.05 × 0.05)
phase              phase      isotropic  ``isotropic`` or ``hg`` child
ior_type           string     (auto)     ``constant``, ``layered``, ``grid`` or ``smooth``;
                                         inferred from the keys below when omitted
ior                float      1.0        the index of a ``constant`` field
bbox_min/bbox_max  point      (shape's)  box the field covers; by default the bounding
                                         box of the shapes whose interior is this medium
                                         (a warning when a given box does not cover them)
ior_bottom/top     float      —          ``layered``: index of the first and last cell
ior_res            int        —          ``layered``: number of cells along ``ior_axis``
ior_values         tensor     —          ``layered``: per-cell indices (instead of the three above)
ior_axis           string     ``y``      ``layered``: the axis the index varies along
ior_grid           tensor or  —          ``grid``: cell indices ``[z, y, x]`` as a TensorXf
                   volume                or a ``gridvolume`` child (e.g. a ``.vol`` file)
ior_n0             float      1.0        ``smooth``: index at ``ior_origin``
ior_origin         point      bbox_min   ``smooth``: reference point of the linear n² field
ior_gradient_n2    vector     (0,0,0)    ``smooth``: ∇(n²) of the linear field
ior_n2_grid        tensor or  —          ``smooth``: n² at grid corners ``[z, y, x]`` (trilinear)
                   volume
ior_step           float      1% of box  ``smooth``: arc length of each ray-equation step,
                                         at least 0.1% of the box's diagonal (a path crosses
                                         the box 100 times within the marcher's limit of
                                         100000 pieces)
radiance           string     basic      ``basic``: radiance / n² is conserved along rays
                                         (the refractive transfer equation, as Mitsuba's
                                         dielectrics); ``plain``: radiance is (the thesis)
=================  =========  =========  ================================================

Every nlvrl integrator follows the ``radiance`` model
(:mod:`nlvrl.media.radiance`): in a non-absorbing medium lit by walls of
radiance Le at index n_e, ``basic`` gives L = Le·n(x)²/n_e² and ``plain``
gives L = Le. In a constant-index medium the two agree.

The shapes whose interior is the medium (and whose exterior is not) must close
it: a cube, a sphere, a closed mesh (edges checked with numpy: each shared by an
even number of faces, the meshes of one boundary taken together), or cylinders
capped by disks. A rectangle, a disk, an uncapped cylinder, a mesh with
boundary edges or a flat boundary is refused by name at the first render
(:func:`scene_medium`): a path leaving through the gap would not know it left.
A layered field's ``ior_res`` is held to the memory budget
(:mod:`nlvrl.memory`) before anything is allocated.

Mitsuba's own integrators see a homogeneous medium (they ignore the index),
which makes the constant-index case a direct reference for nlvrl's
integrators. nlvrl's integrators follow the curved rays through
:mod:`nlvrl.media.marcher`.

Example::

    medium = {'type': 'nlvrl_nonlinear', 'sigma_t': 0.05, 'scale': 0.05, 'albedo': 0.25,
              'ior_bottom': 1.0, 'ior_top': 0.95, 'ior_res': 640,
              'bbox_min': [-400, -150, -400], 'bbox_max': [400, 150, 400]}
"""

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import memory
from nlvrl._device import medium_pointer
from nlvrl.media.fields import ConstantField, GridField, LayeredField, SmoothField
from nlvrl.media.marcher import MAX_PIECES
from nlvrl.media.phase import phase_g
from nlvrl.media.radiance import RADIANCE_MODELS
from nlvrl.params import named_factory, read_choice, read_float, read_integer

PLUGIN_NAME = "nlvrl_nonlinear"
PLUGIN_KIND = "medium"
# Box diagonals a path must be able to cross within the marcher's MAX_PIECES (scatterings
# and reflections send it across many times): the smallest ior_step allowed.
BOX_CROSSINGS = 100
IOR_TYPES = ("constant", "layered", "grid", "smooth")
# The properties each field type reads. The medium hands every ior*/bbox* key to
# field_from_properties (the box may come later), which marks them all read for
# Mitsuba's check of unreferenced properties: a mistyped one is refused here.
_BOX = ("bbox_min", "bbox_max")
FIELD_PROPERTIES = {
    "constant": ("ior",) + _BOX,
    "layered": ("ior_bottom", "ior_top", "ior_res", "ior_values", "ior_axis") + _BOX,
    "grid": ("ior_grid",) + _BOX,
    "smooth": ("ior_n0", "ior_origin", "ior_gradient_n2", "ior_n2_grid", "ior_step") + _BOX,
}


def _refuse_other_properties(keys, ior_type):
    """A ValueError naming the ior*/bbox* keys that ``ior_type`` does not read, and the ones it does."""
    unknown = sorted(set(keys) - set(FIELD_PROPERTIES[ior_type]) - {"ior_type"})
    if unknown:
        raise ValueError(f"{PLUGIN_NAME}: ior_type {ior_type!r} does not take {', '.join(map(repr, unknown))}; "
                         f"its properties: {', '.join(FIELD_PROPERTIES[ior_type])}")


def _array_property(props, key):
    """A numpy array from a TensorXf property or a single-channel volume child."""
    value = props[key]
    if isinstance(value, mi.Volume):
        data = np.array(mi.traverse(value)["data"])
        if data.ndim != 4 or data.shape[-1] != 1:
            raise ValueError(f"{PLUGIN_NAME}: '{key}' must be a single-channel volume, got data of shape {data.shape}")
        return data[..., 0]
    try:
        return np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{PLUGIN_NAME}: '{key}' must be a TensorXf or a volume, got {type(value).__name__}") from None


def field_from_properties(props, box=None, provisional=False):
    """Build the index field named by the ``ior_*`` properties (a mapping).

    ``box`` ``(min, max)`` is used when the properties give no ``bbox_min``/``bbox_max``;
    ``provisional``: it stands in for the boundary shape's box, still unknown, so the
    smallest ``ior_step`` (relative to the box) is left to the real one.
    """
    keys = set(props.keys())
    ior_type = props.get("ior_type", None)
    if ior_type is None:
        ior_type = ("layered" if keys & {"ior_bottom", "ior_values"} else "grid" if "ior_grid" in keys
                    else "smooth" if keys & {"ior_gradient_n2", "ior_n2_grid"} else "constant")
    if ior_type not in IOR_TYPES:
        raise ValueError(f"{PLUGIN_NAME}: unknown ior_type {ior_type!r}; allowed: {', '.join(IOR_TYPES)}")
    _refuse_other_properties(keys, ior_type)
    if ior_type == "constant":
        props.get("bbox_min"), props.get("bbox_max")  # optional here: the box is the boundary shape's
        return ConstantField(read_float(props, "ior", 1.0, minimum=0.0, exclusive_minimum=True))
    if ("bbox_min" in keys) != ("bbox_max" in keys):
        raise ValueError(f"{PLUGIN_NAME}: give both 'bbox_min' and 'bbox_max', or neither (the box of the "
                         "medium's boundary shape)")
    if "bbox_min" not in keys:
        if box is None:
            raise ValueError(f"{PLUGIN_NAME}: ior_type {ior_type!r} needs 'bbox_min' and 'bbox_max', or a "
                             "boundary shape whose interior is this medium")
        props = {**{key: props[key] for key in keys}, "bbox_min": box[0], "bbox_max": box[1]}
    lo, hi = np.array(props["bbox_min"], float), np.array(props["bbox_max"], float)
    if ior_type == "layered":
        axis = props.get("ior_axis", "y")
        if "ior_values" in keys:
            conflicting = sorted(keys & {"ior_bottom", "ior_top", "ior_res"})
            if conflicting:
                raise ValueError(f"{PLUGIN_NAME}: give 'ior_values' or 'ior_bottom'/'ior_top'/'ior_res', "
                                 f"not both (also got {', '.join(conflicting)})")
            values = _array_property(props, "ior_values")
            if sum(size > 1 for size in values.shape) > 1:
                raise ValueError(f"{PLUGIN_NAME}: 'ior_values' must be 1-D (one index per layer), got shape {values.shape}")
            return LayeredField(values, lo, hi, axis)
        for key in ("ior_bottom", "ior_top", "ior_res"):
            if key not in keys:
                raise ValueError(f"{PLUGIN_NAME}: a layered field needs '{key}' (or 'ior_values')")
        resolution = read_integer(props, "ior_res", None, minimum=1)
        memory.check([("ior_res", f"layered index field ({resolution} cells)",
                       resolution * memory.LAYERED_CELL_BYTES)], plugin=PLUGIN_NAME)
        bottom, top = (read_float(props, key, None, minimum=0.0, exclusive_minimum=True)
                       for key in ("ior_bottom", "ior_top"))
        return LayeredField.linear(bottom, top, resolution, lo, hi, axis)
    if ior_type == "grid":
        if "ior_grid" not in keys:
            raise ValueError(f"{PLUGIN_NAME}: a grid field needs 'ior_grid' (tensor [z, y, x] or gridvolume)")
        return GridField(_array_property(props, "ior_grid"), lo, hi)
    diagonal = float(np.linalg.norm(hi - lo))
    step = read_float(props, "ior_step", 0.01 * diagonal, minimum=0.0, exclusive_minimum=True)
    smallest = BOX_CROSSINGS * diagonal / MAX_PIECES
    if step < smallest and not (provisional and "bbox_min" not in keys):
        raise ValueError(f"{PLUGIN_NAME}: ior_step: must be >= {smallest:g} for this box (diagonal {diagonal:g}: "
                         f"{BOX_CROSSINGS} crossings within the marcher's {MAX_PIECES} pieces per path), got {step:g}")
    if "ior_n2_grid" in keys:
        return SmoothField(lo, hi, step, n2_grid=_array_property(props, "ior_n2_grid"))
    return SmoothField(lo, hi, step, n0=read_float(props, "ior_n0", 1.0, minimum=0.0, exclusive_minimum=True),
                       origin=np.array(props.get("ior_origin", lo), float),
                       gradient_n2=np.array(props.get("ior_gradient_n2", [0.0, 0.0, 0.0]), float))


RIM_SAMPLES = 8   # points of a disk's or a cylinder end's rim matched against the other rims


def _shape_name(shape):
    """A shape by its id, or as the mesh Mitsuba merged (meshes of equal BSDF and media lose theirs)."""
    return f"shape {shape.id()!r}" if shape.id() else "a mesh merged from the shapes sharing its BSDF and media"


def _weld(points, scale):
    """Indices of ``points`` (n, 3) merged where they agree to 1e-6 × ``scale`` (meshes repeat
    a corner per face, for its normal)."""
    _, welded = np.unique(np.round(points / (1e-6 * scale)), axis=0, return_inverse=True)
    return welded.ravel()


def _mesh_vertices(mesh):
    return np.array(mesh.vertex_positions_buffer(), np.float64).reshape(-1, 3)


def _shape_box(shape):
    """(min, max) of a shape: a mesh's from its vertices (a mesh Mitsuba merged from several
    has no box of its own)."""
    if shape.is_mesh():
        vertices = _mesh_vertices(shape)
        return vertices.min(axis=0), vertices.max(axis=0)
    box = shape.bbox()
    return np.array(box.min, float), np.array(box.max, float)


def _open_edges(meshes, scale):
    """Per mesh, a midpoint of its edges used by an odd number of faces of all ``meshes``
    together, and their count (a closed boundary uses each edge an even number of times:
    twice, or four times where two closed parts touch)."""
    vertices = np.concatenate([_mesh_vertices(m) for m in meshes])
    offsets = np.cumsum([0] + [m.vertex_count() for m in meshes])
    faces = np.concatenate([np.array(m.faces_buffer(), np.int64).reshape(-1, 3) + offset
                            for m, offset in zip(meshes, offsets)])
    owner = np.repeat(np.arange(len(meshes)), [m.face_count() for m in meshes])
    welded = _weld(vertices, scale)
    corners = welded[faces]
    pairs = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.sort(np.concatenate([corners[:, [0, 1]], corners[:, [1, 2]], corners[:, [2, 0]]]), axis=1)
    edge_owner = np.tile(owner, 3)
    proper = edges[:, 0] != edges[:, 1]   # a face with two welded corners adds no edge
    edges, edge_owner, pairs = edges[proper], edge_owner[proper], pairs[proper]
    _, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    odd = counts[inverse.ravel()] % 2 == 1
    found = []
    for index in range(len(meshes)):
        mine = np.flatnonzero(odd & (edge_owner == index))
        found.append((len(mine), vertices[pairs[mine[0]]].mean(axis=0) if len(mine) else None))
    return found


def _rims(shape):
    """The open rims of a disk or a cylinder: (local-to-world matrix, local z of the rim) pairs."""
    matrix = np.array(mi.traverse(shape)["to_world"].matrix, np.float64).reshape(4, 4)
    return [(matrix, 0.0)] if shape.shape_type() == int(mi.ShapeType.Disk) else [(matrix, 0.0), (matrix, 1.0)]


def _rim_points(rim):
    matrix, z = rim
    angle = 2 * np.pi * np.arange(RIM_SAMPLES) / RIM_SAMPLES
    local = np.stack([np.cos(angle), np.sin(angle), np.full_like(angle, z), np.ones_like(angle)])
    return (matrix @ local)[:3].T


def _on_rim(points, rim, tolerance=1e-4):
    """Whether every point lies on ``rim`` (the unit circle at local z, mapped by its matrix)."""
    matrix, z = rim
    local = np.linalg.solve(matrix, np.vstack([points.T, np.ones(len(points))]))[:3]
    return bool(np.all(np.abs(local[2] - z) < tolerance) and np.all(np.abs(np.hypot(local[0], local[1]) - 1) < tolerance))


def check_boundary(shapes):
    """Refuse, by name, boundary ``shapes`` (interior the medium) that do not close it: a flat
    boundary, a rectangle or mesh with edges of one face, a disk or cylinder end that no
    other rim caps (the rims are matched at :data:`RIM_SAMPLES` points)."""
    names = ", ".join(_shape_name(shape) for shape in shapes)
    boxes = [_shape_box(shape) for shape in shapes]
    lo, hi = np.min([box[0] for box in boxes], axis=0), np.max([box[1] for box in boxes], axis=0)
    scale = max(float(np.max(hi - lo)), 1e-30)
    if np.any(hi - lo <= 1e-6 * scale):
        raise ValueError(f"{PLUGIN_NAME}: the medium's boundary ({names}) is flat (its box is {lo.tolist()}–"
                         f"{hi.tolist()}): a surface bounds no volume; bound the medium with a closed shape "
                         "(a cube, a sphere, a closed mesh)")
    meshes = [shape for shape in shapes if shape.is_mesh()]
    if meshes:
        for mesh, (count, at) in zip(meshes, _open_edges(meshes, scale)):
            if count:
                kind = "a rectangle bounds no volume" if mesh.shape_type() == int(mi.ShapeType.Rectangle) else \
                    f"{count} of its edges belong to one face only, one at {np.round(at, 6).tolist()}"
                raise ValueError(f"{PLUGIN_NAME}: the medium's boundary is open at {_shape_name(mesh)} ({kind}): "
                                 "paths leaving through the gap would not know they left the medium; close it "
                                 "(a cube, a sphere, a closed mesh)")
    round_shapes = [shape for shape in shapes if shape.shape_type() in (int(mi.ShapeType.Disk),
                                                                        int(mi.ShapeType.Cylinder))]
    rims = [(shape, rim) for shape in round_shapes for rim in _rims(shape)]
    for shape, rim in rims:
        points = _rim_points(rim)
        if not any(other is not shape and _on_rim(points, other_rim) for other, other_rim in rims):
            kind = "a disk that caps no cylinder" if shape.shape_type() == int(mi.ShapeType.Disk) else \
                "a cylinder is open at its ends"
            raise ValueError(f"{PLUGIN_NAME}: the medium's boundary is open at {_shape_name(shape)} ({kind}): "
                             "paths leaving through the gap would not know they left the medium; cap a cylinder "
                             "with two disks, or use a closed shape (a cube, a sphere, a closed mesh)")


class NonlinearMedium(mi.Medium):
    __doc__ = __doc__

    def __init__(self, props):
        super().__init__(props)
        scale = read_float(props, "scale", 1.0, minimum=0.0)
        self.sigma_t = read_float(props, "sigma_t", 1.0, minimum=0.0) * scale
        self.albedo = read_float(props, "albedo", 0.8, minimum=0.0, maximum=1.0)
        self.sigma_s = self.sigma_t * self.albedo
        self.g = phase_g(self.phase_function())
        self.radiance = read_choice(props, "radiance", "basic", RADIANCE_MODELS)
        # The field's properties, kept to build it once the boundary shape's box is known
        # (scene_medium); a unit box checks every one of them now, before any work.
        self._field_props = {key: props[key] for key in props.keys() if key.startswith(("ior", "bbox"))}
        self._field = field_from_properties(self._field_props, box=((0, 0, 0), (1, 1, 1)), provisional=True)
        self._bound = "bbox_min" in self._field_props or isinstance(self._field, ConstantField)
        self._bound_scenes = set()   # scenes bind() has seen (it warns once per scene)
        self.m_is_homogeneous = True
        self.m_has_spectral_extinction = False

    @property
    def field(self):
        """The refractive-index field (:mod:`nlvrl.media.fields`)."""
        if not self._bound:
            raise RuntimeError(f"{PLUGIN_NAME}: the field's box comes from the medium's boundary shape; "
                               "get the medium through nlvrl.media.nonlinear.scene_medium(scene)")
        return self._field

    def bind(self, scene):
        """Refuse a boundary that does not close the medium (:func:`check_boundary`); take the
        field's box from the shapes whose interior is this medium when none was given; warn
        when a given box does not cover them. Called by :func:`scene_medium`."""
        inside = [shape for shape in scene.shapes() if shape.interior_medium() is self]
        # Shapes with the medium on both sides are walls in it, not its boundary.
        boundary = [shape for shape in inside if shape.exterior_medium() is not self]
        if boundary:
            check_boundary(boundary)
        boxes = [_shape_box(shape) for shape in inside]
        if not boxes:
            if not self._bound:
                raise ValueError(f"{PLUGIN_NAME}: no 'bbox_min'/'bbox_max' and no shape whose interior is "
                                 "this medium to take the box from")
            return
        lo = np.min([box[0] for box in boxes], axis=0)
        hi = np.max([box[1] for box in boxes], axis=0)
        if not self._bound:
            self._field = field_from_properties(self._field_props, box=(lo.tolist(), hi.tolist()))
            self._bound = True
        elif "bbox_min" in self._field_props:
            given_lo = np.array(self._field_props["bbox_min"], float)
            given_hi = np.array(self._field_props["bbox_max"], float)
            slack = 1e-4 * max(float(np.max(np.abs(np.concatenate([lo, hi])))), 1.0)
            if np.any(given_lo > lo + slack) or np.any(given_hi < hi - slack):
                mi.Log(mi.LogLevel.Warn, f"{PLUGIN_NAME}: bbox_min/bbox_max {given_lo.tolist()}–{given_hi.tolist()} "
                                         f"do not cover the medium's boundary shape ({lo.tolist()}–{hi.tolist()}); "
                                         "outside the box the index is that of the nearest cell")

    def get_majorant(self, mei, active=True):
        return mi.UnpolarizedSpectrum(self.sigma_t)

    def get_scattering_coefficients(self, mei, active=True):
        sigma_t = mi.UnpolarizedSpectrum(self.sigma_t)
        # (σs, σn, σt): the middle one is the null-collision coefficient.
        return sigma_t * self.albedo, mi.UnpolarizedSpectrum(0.0), sigma_t

    def intersect_aabb(self, ray):
        return mi.Bool(True), mi.Float(0.0), mi.Float(dr.inf)

    def traverse(self, callback):
        pass

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        return (f"NonlinearMedium[sigma_t={self.sigma_t}, albedo={self.albedo}, g={self.g}, "
                f"field={type(self.field).__name__}, radiance={self.radiance}]")


def scene_medium(scene):
    """The scene's single ``nlvrl_nonlinear`` medium, or None.

    Raises ValueError when several distinct ones are present (the marcher
    follows one medium), and when the scene holds a medium of another kind
    (Mitsuba's ``homogeneous`` or ``heterogeneous``), which the integrators
    would otherwise pass through as vacuum: an image silently without it.
    """
    found = []
    sensor_medium = scene.sensors()[0].get_medium() if scene.sensors() else None
    media = [m for shape in scene.shapes() for m in (shape.interior_medium(), shape.exterior_medium())]
    for medium in media + [sensor_medium]:
        if medium is None:
            continue
        if not isinstance(medium, NonlinearMedium):
            kind = str(medium).split("[")[0]
            raise ValueError(f"scene: nlvrl integrators render {PLUGIN_NAME} media only; the scene holds "
                             f"a {kind} (id {medium.id()!r}). Use {PLUGIN_NAME} (ior_type='constant' for a "
                             "medium of constant index)")
        if all(medium is not m for m in found):
            found.append(medium)
    if len(found) > 1:
        raise ValueError(f"scene: nlvrl integrators support one {PLUGIN_NAME} medium per scene, found {len(found)}")
    if not found:
        return None
    if id(scene) not in found[0]._bound_scenes:
        found[0].bind(scene)
        found[0]._bound_scenes.add(id(scene))
    return found[0]


def starts_inside(ray_medium, medium, width):
    """Per lane, whether rays whose Mitsuba medium is ``ray_medium`` (the
    ``medium`` argument of ``sample()``) start inside the nlvrl ``medium``."""
    if medium is None:
        return dr.zeros(mi.Bool, width)
    return mi.Bool(ray_medium == medium_pointer(medium)) | dr.zeros(mi.Bool, width)


mi.register_medium(PLUGIN_NAME, named_factory(PLUGIN_NAME, NonlinearMedium))
