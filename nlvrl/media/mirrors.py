"""Planar mirrors and the camera's images in them: connections to a pinhole through
chains of mirrors by the method of images (``nlvrl_lighttrace``, ``docs/design.md`` §14).

A **planar mirror** is one plane of a shape whose BSDF has a delta reflection and no
other lobe (Mitsuba's ``conductor``, also inside ``twosided``; not a normal or bump
map, which tilt the reflection) and whose faces in that plane have shading normals
along the plane's normal. Mitsuba turns a ``rectangle`` into a mesh and merges meshes
that share a BSDF (the laser tank's floor and wall are one mesh of two planes), so
:func:`planar_mirrors` groups each such mesh's faces by plane: every plane is a
mirror, its extent the union of its faces. A shape whose faces lie in more than
:data:`MAX_PLANES_PER_SHAPE` planes is taken as curved and skipped with a warning
(light that reaches the camera through it is not rendered).

**Images.** R_m reflects a point across mirror m's plane. For a sequence
(m_1, …, m_k) of mirrors, m_1 the one nearest the light's vertex and m_k the one
nearest the camera c, light goes x → h_1 (on m_1) → … → h_k (on m_k) → c. Unfolded,
that path is the straight line from x to the camera's image
c_1 = R_{m_1} R_{m_2} ⋯ R_{m_k} c, of the same length: leg i runs from h_{i−1}
(h_0 = x) toward c_i = R_{m_i} ⋯ R_{m_k} c and meets m_i on the way; the real
camera sees x along its last leg, at the apparent position T x with
T = R_{m_k} ⋯ R_{m_1} (|T x − c| = |x − c_1|). :class:`MirrorImage` holds the c_i
and T of one sequence, :func:`mirror_sequences` lists the ordered sequences of
distinct successive mirrors (a plane cannot reflect twice in a row).

:func:`reflection_leg` walks one leg on the device: the first non-null surface on
the line toward c_i must be m_i (the shape and one of the plane's faces), and the
mirror's reflectance there is its BSDF's delta lobe (``bsdf.sample`` in importance
mode, as the photon pass samples it).
"""
import dataclasses
import itertools

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl.media import marcher

#: More planes than this in one delta-reflection shape: a curved mirror, not planar ones.
MAX_PLANES_PER_SHAPE = 16
#: Faces belong to one plane when their normals agree to this (1 − cos) ...
NORMAL_TOLERANCE = 1e-5
#: ... and their offsets to this fraction of the shape's extent.
OFFSET_TOLERANCE = 1e-5
#: BSDF classes whose reflection is not about the geometric normal.
TILTING_BSDFS = ("NormalMap", "BumpMap")


@dataclasses.dataclass(frozen=True)
class PlanarMirror:
    """One plane of a delta-reflection shape (module docstring)."""
    shape: object           # the mi.Shape (a mesh)
    name: str               # for messages: the shape's id, and the plane's number where it has several
    faces: np.ndarray       # the shape's faces in this plane
    group: int              # the plane's number among the shape's planes
    normal: np.ndarray      # unit normal (float64)
    offset: float           # normal · p on the plane

    def matrix(self):
        """The reflection across the plane, as a 4×4 affine matrix (float64)."""
        n = self.normal
        m = np.eye(4)
        m[:3, :3] -= 2.0 * np.outer(n, n)
        m[:3, 3] = 2.0 * self.offset * n
        return m


def _is_mirror_bsdf(bsdf):
    """A BSDF whose only lobe is a delta reflection about the geometric normal."""
    lobes = int(bsdf.flags()) & int(mi.BSDFFlags.All)
    return lobes == int(mi.BSDFFlags.DeltaReflection) and not str(bsdf).startswith(TILTING_BSDFS)


def _world_mesh(shape):
    """(positions, faces, normals or None) of a mesh, float64. Mitsuba's mesh buffers are in
    world space, a ``rectangle``'s included (its ``to_world`` is baked into them)."""
    positions = np.array(shape.vertex_positions_buffer(), np.float64).reshape(-1, 3)
    faces = np.array(shape.faces_buffer(), np.int64).reshape(-1, 3)
    normals = (np.array(shape.vertex_normals_buffer(), np.float64).reshape(-1, 3)
               if shape.has_vertex_normals() else None)
    return positions, faces, normals


def _planes(positions, faces):
    """Group faces by plane: (label per face, -1 for degenerate faces; [(normal, offset)])."""
    a, b, c = (positions[faces[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    area = np.linalg.norm(cross, axis=1)
    extent = max(float(np.ptp(positions, axis=0).max()), 1e-30)
    valid = area > 1e-12 * extent * extent
    normal = np.zeros_like(cross)
    normal[valid] = cross[valid] / area[valid, None]
    # One sign per plane: the largest component positive.
    sign = np.sign(normal[np.arange(len(normal)), np.argmax(np.abs(normal), axis=1)])
    normal *= np.where(sign == 0, 1.0, sign)[:, None]
    offset = np.einsum("ij,ij->i", normal, a)
    labels = np.full(len(faces), -1)
    planes = []
    for face in np.flatnonzero(valid):
        for index, (n, d) in enumerate(planes):
            if 1.0 - float(normal[face] @ n) < NORMAL_TOLERANCE and abs(offset[face] - d) < OFFSET_TOLERANCE * extent:
                labels[face] = index
                break
        else:
            if len(planes) == MAX_PLANES_PER_SHAPE:
                return None, None
            labels[face] = len(planes)
            planes.append((normal[face], float(offset[face])))
    return labels, planes


def planar_mirrors(scene):
    """The scene's planar mirrors (module docstring), in the order of its shapes and planes."""
    mirrors = []
    for shape in scene.shapes():
        if not _is_mirror_bsdf(shape.bsdf()):
            continue
        name = shape.id() or str(shape).split("[")[0]
        if not shape.is_mesh():
            mi.Log(mi.LogLevel.Warn, f"mirrors: {name} is not a mesh; light reaching the camera through it "
                                     "is not rendered")
            continue
        positions, faces, normals = _world_mesh(shape)
        labels, planes = _planes(positions, faces)
        if planes is None:
            mi.Log(mi.LogLevel.Warn, f"mirrors: {name} has faces in more than {MAX_PLANES_PER_SHAPE} planes "
                                     "(curved); light reaching the camera through it is not rendered")
            continue
        for group, (normal, offset) in enumerate(planes):
            in_plane = np.flatnonzero(labels == group)
            if normals is not None:
                corner_normals = normals[faces[in_plane].ravel()]
                corner_normals /= np.linalg.norm(corner_normals, axis=1, keepdims=True)
                if np.any(np.abs(corner_normals @ normal) < 1.0 - NORMAL_TOLERANCE):
                    mi.Log(mi.LogLevel.Warn, f"mirrors: plane {group} of {name} has shading normals off its "
                                             "plane's; light reaching the camera through it is not rendered")
                    continue
            label = name if len(planes) == 1 else f"{name} (plane {group})"
            mirrors.append(PlanarMirror(shape, label, in_plane, group, normal, offset))
    return mirrors


def _clip(polygon, normal, offset):
    """The part of ``polygon`` ((n, 3) vertices) where normal · p ≥ offset (Sutherland–Hodgman)."""
    kept = []
    for k in range(len(polygon)):
        p, q = polygon[k], polygon[(k + 1) % len(polygon)]
        dp, dq = normal @ p - offset, normal @ q - offset
        if dp >= 0:
            kept.append(p)
        if (dp >= 0) != (dq >= 0):
            kept.append(p + (q - p) * (dp / (dp - dq)))
    return np.array(kept).reshape(-1, 3)


def in_view(mirror, camera, corners, forward, near):
    """Whether some face of ``mirror`` lies in the camera's frustum: the pyramid from
    ``camera`` through the film's corner directions ``corners`` ((4, 3), in order around the
    film), beyond the near-clip plane (float64, with a margin of 1e-6 of the face's size).
    Light reaching the camera through mirrors always leaves the last one in view, so the
    sequences that end on a mirror out of view are skipped."""
    corners = np.asarray(corners, np.float64)
    sides = [np.cross(corners[k], corners[(k + 1) % 4]) for k in range(4)]
    sides = [n if n @ forward > 0 else -n for n in sides]
    positions, faces, _ = _world_mesh(mirror.shape)
    for face in mirror.faces:
        polygon = positions[faces[face]]
        margin = 1e-6 * float(np.ptp(polygon, axis=0).max() + np.linalg.norm(polygon[0] - camera))
        polygon = _clip(polygon, forward, forward @ camera + near - margin)
        for n in sides:
            if len(polygon):
                polygon = _clip(polygon, n / np.linalg.norm(n), n @ camera / np.linalg.norm(n) - margin)
        if len(polygon):
            return True
    return False


def mirror_sequences(count, bounces):
    """Every ordered sequence of 1 … ``bounces`` mirror indices (of ``count``) whose successive
    mirrors differ, shortest first (tuples, the vertex's side first)."""
    sequences = []
    for length in range(1, bounces + 1):
        sequences += [seq for seq in itertools.product(range(count), repeat=length)
                      if all(a != b for a, b in zip(seq, seq[1:]))]
    return sequences


def _apply(matrix, point):
    return matrix[:3, :3] @ point + matrix[:3, 3]


@dataclasses.dataclass(frozen=True)
class MirrorImage:
    """The camera's images for one mirror sequence (module docstring): ``targets[i]`` is
    c_{i+1}, the point leg i heads for (float64); ``apparent`` is T (4×4)."""
    mirrors: tuple
    targets: tuple
    apparent: np.ndarray

    @classmethod
    def of(cls, mirrors, camera):
        """The images of the point ``camera`` for ``mirrors`` (the vertex's side first)."""
        camera = np.asarray(camera, np.float64)
        targets, image = [], camera
        for mirror in reversed(mirrors):
            image = _apply(mirror.matrix(), image)
            targets.append(image)
        apparent = np.eye(4)
        for mirror in mirrors:
            apparent = mirror.matrix() @ apparent
        return cls(tuple(mirrors), tuple(reversed(targets)), apparent)

    def apparent_positions(self, points):
        """T x for an (n, 3) array of points (float64)."""
        return np.asarray(points, np.float64) @ self.apparent[:3, :3].T + self.apparent[:3, 3]

    def device_apparent(self):
        """``f(Point3f) -> Point3f``: T on the device, its entries opaque (the camera moves)."""
        rows = [dr.opaque(mi.Vector3f, [float(v) for v in self.apparent[k, :3]]) for k in range(3)]
        shift = dr.opaque(mi.Vector3f, [float(v) for v in self.apparent[:3, 3]])

        def apply(p):
            p = mi.Vector3f(p)
            return mi.Point3f(dr.dot(rows[0], p), dr.dot(rows[1], p), dr.dot(rows[2], p)) + shift
        return apply

    def device_targets(self):
        """The c_i as opaque Point3f."""
        return [dr.opaque(mi.Point3f, [float(v) for v in target]) for target in self.targets]


def face_labels(mirrors):
    """Per shape of ``mirrors``: an opaque UInt32 array with the plane number of each face
    (2^32 − 1 for faces in no mirror's plane), keyed by the shape's id(...)."""
    tables = {}
    for mirror in mirrors:
        key = id(mirror.shape)
        if key not in tables:
            tables[key] = np.full(mirror.shape.face_count(), 0xFFFFFFFF, np.uint32)
        tables[key][mirror.faces] = mirror.group
    return {key: mi.UInt32(table) for key, table in tables.items()}


def on_mirror(mirrors, labels):
    """``test(si, active) -> Bool``: whether ``si`` lies on one of ``mirrors`` (its shape, and a
    face of the mirror's plane); ``labels`` from :func:`face_labels`."""
    tests = [(mi.ShapePtr(m.shape), labels[id(m.shape)], dr.opaque(mi.UInt32, m.group)) for m in mirrors]

    def test(si, active):
        found = dr.zeros(mi.Bool, dr.width(si.p))
        for shape_ptr, table, group in tests:
            hit = mi.Bool(active) & si.is_valid() & (si.shape == shape_ptr)
            found |= hit & (dr.gather(mi.UInt32, table, si.prim_index, hit) == group)
        return found
    return test


def reflectance(si, direction, active):
    """The weight of the delta lobe of ``si``'s BSDF (a mirror's reflectance, with its Fresnel
    term) for light arriving along ``direction``; sets ``si.wi``."""
    si.wi = si.to_local(-direction)
    _, weight = si.bsdf().sample(mi.BSDFContext(mi.TransportMode.Importance), si, 0.5, mi.Point2f(0.5), active)
    return dr.select(active, weight, 0.0)


def mirror_reflection(is_mirror, event, bounces, active):
    """(reflects, reflectance, next direction) of a marcher ``event``: where it ends on a planar
    mirror (``is_mirror``: :func:`on_mirror`) after fewer than ``bounces`` reflections, the
    reflected direction and the mirror's reflectance (:func:`reflectance`); elsewhere the piece's
    direction and 1. Differentiable in the piece (the hit point's derivatives are Mitsuba's)."""
    si = mi.SurfaceInteraction3f(event.si)
    reflects = is_mirror(si, mi.Bool(active) & (event.kind == marcher.SURFACE) & (event.depth < bounces))
    weight = dr.select(reflects, reflectance(si, event.direction, reflects), 1.0)
    return reflects, weight, dr.select(reflects, si.to_world(mi.reflect(si.wi)), event.direction)


def reflection_leg(scene, first_surface, mirror, labels):
    """``leg(origin, target, active) -> (si, reflectance, hit)``: from ``origin`` toward
    ``target`` (an image of the camera beyond ``mirror``), the first non-null surface
    ``si`` (``first_surface``: :func:`nlvrl.media.connections.first_surface`), whether it
    is ``mirror`` (its shape and a face of its plane), and the mirror's reflectance for
    light arriving along the leg (:func:`reflectance`)."""
    is_mirror = on_mirror([mirror], labels)

    def leg(origin, target, active):
        si = first_surface(origin, target, active)
        hit = is_mirror(si, active)
        return si, reflectance(si, dr.normalize(mi.Vector3f(target) - mi.Vector3f(origin)), hit), hit
    return leg
