"""Marcher benchmarks: ``python -m nlvrl.bench marcher``.

Figures (each with its baseline measured in the same run, or a published one
where named):

- ``marcher.layered_steps``: cell steps (FACE events) per second of
  :func:`nlvrl.media.marcher.march` through the laser tank's 1×640×1 field
  (σt = 0, mirrors and boundary intersected as usual), random rays inside the
  box; against docs/design.md §3's 370 M/s for a bare layered Snell/TIR loop, and
  in ``extra`` against such a bare loop timed in the same run.
- ``marcher.grid64_steps``: the same through a 64³ grid whose every face is
  an index change; against docs/design.md §3's 145 M/s, and a bare DDA loop timed
  in the same run.
- ``volpath.constant_vs_mitsuba``: ``nlvrl_volpath`` on the constant-index
  Cornell box against Mitsuba's ``volpath`` on the same scene and spp
  (Mitsuba's also does next-event estimation: the figure is time per sample).
- ``laser.curved_vs_straight_camera``: camera rays of the laser scene marched
  to their first surface through the layered field, against the same with a
  constant index (``nonlinear=False``); ``laser.curved_vs_straight_volpath``:
  the same comparison for whole ``nlvrl_volpath`` paths.
"""
import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import scenes
from nlvrl.bench import Figure, benchmark, time_call
from nlvrl.media import marcher
from nlvrl.media.fields import _refract_axis
from nlvrl.media.nonlinear import scene_medium

DESIGN_LAYERED_STEPS = 370e6
DESIGN_GRID64_STEPS = 145e6
RAYS = 1 << 16
REPEATS = 5


def _random_rays(box_min, box_max, count, seed=1):
    """Points uniform in the box (shrunk by 1%) and uniform directions, as owned Dr.Jit arrays."""
    rng = np.random.default_rng(seed)
    box_min, box_max = np.asarray(box_min, float), np.asarray(box_max, float)
    centre, half = (box_min + box_max) / 2, (box_max - box_min) / 2 * 0.99
    points = rng.uniform(centre - half, centre + half, (count, 3))
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]

    def owned(columns, vector_type):
        return vector_type(*[mi.Float(np.ascontiguousarray(columns[:, a], np.float32)) + dr.opaque(mi.Float, 0)
                             for a in range(3)])
    return owned(points, mi.Point3f), owned(directions, mi.Vector3f)


@dataclasses.dataclass
class FaceCount:
    faces: mi.UInt32  # FACE events so far


def _count_faces(event, state, sampler):
    """Follow rays through faces and mirrors; stop where they leave the medium."""
    state.faces += mi.UInt32(event.kind == marcher.FACE)
    n = event.si.n
    mirrored = event.direction - 2.0 * dr.dot(event.direction, n) * n
    keep = (event.kind == marcher.FACE) | (event.kind == marcher.SURFACE)
    return state, mirrored, keep


def _face_rate(scene, origins, directions):
    """(FACE events per second, events, timing) of marching rays that start inside."""
    medium = scene_medium(scene)
    sampler = mi.load_dict({"type": "independent"})
    width = dr.width(origins)
    result = {}

    def run():
        sampler.seed(0, width)
        state, _ = marcher.march(scene, medium, origins, directions, dr.full(mi.Bool, True, width), sampler,
                                 _count_faces, FaceCount(dr.zeros(mi.UInt32, width)), report_faces=True)
        result["faces"] = state.faces
        dr.eval(state.faces)

    timing = time_call(run, repeats=REPEATS)
    faces = int(dr.sum(result["faces"])[0])
    return faces / timing.median_s, faces, timing


def _bare_layered_rate(values, y_min, y_max, half_width, count):
    """A bare layered Snell/TIR loop (no scene, no events): the §5 microbenchmark."""
    resolution = len(values)
    cell = (y_max - y_min) / resolution
    table = mi.Float(np.asarray(values, np.float32)) + dr.opaque(mi.Float, 0)
    origins, directions = _random_rays([-half_width, y_min, -half_width], [half_width, y_max, half_width], count)
    result = {}

    def run():
        x, y = mi.Float(origins.x), mi.Float(origins.y)
        d = mi.Vector3f(directions)
        k = dr.clip(mi.Int32(dr.floor((y - y_min) / cell)), 0, resolution - 1)
        steps = dr.zeros(mi.UInt32, count)
        alive = dr.full(mi.Bool, True, count)

        def body(x, y, d, k, steps, alive):
            up = d.y > 0
            face_y = y_min + mi.Float(dr.select(up, k + 1, k)) * cell
            t = dr.maximum((face_y - y) / d.y, 0.0)
            beyond = dr.select(up, k + 1, k - 1)
            x_end = dr.fma(d.x, t, x)
            alive = (beyond >= 0) & (beyond < resolution) & (dr.abs(x_end) < half_width)
            n1 = dr.gather(mi.Float, table, mi.UInt32(k))
            n2 = dr.gather(mi.Float, table, mi.UInt32(dr.clip(beyond, 0, resolution - 1)))
            d, tir = _refract_axis(d, 1, n1, n2)
            k = dr.select(tir, k, beyond)
            return x_end, face_y, d, k, steps + mi.UInt32(alive), alive

        state = dr.while_loop((x, y, d, k, steps, alive), lambda *s: s[-1], body)
        result["steps"] = state[4]
        dr.eval(result["steps"])

    timing = time_call(run, repeats=REPEATS)
    steps = int(dr.sum(result["steps"])[0])
    return steps / timing.median_s


def _bare_grid_rate(values, count):
    """A bare 3-D DDA over a grid in [-1, 1]³ counting index changes, with refraction."""
    nz, ny, nx = values.shape
    table = mi.Float(np.ascontiguousarray(values, np.float32).ravel()) + dr.opaque(mi.Float, 0)
    res = (nx, ny, nz)
    origins, directions = _random_rays([-1, -1, -1], [1, 1, 1], count)
    result = {}

    def linear(c):
        return mi.UInt32((c[2] * ny + c[1]) * nx + c[0])

    def run():
        p, d = mi.Point3f(origins), mi.Vector3f(directions)
        c = mi.Vector3i(0)
        for a in range(3):
            c[a] = dr.clip(mi.Int32(dr.floor((p[a] + 1.0) * 0.5 * res[a])), 0, res[a] - 1)
        steps = dr.zeros(mi.UInt32, count)
        alive = dr.full(mi.Bool, True, count)

        def body(p, d, c, steps, alive):
            t_axis = mi.Vector3f(0)
            for a in range(3):
                boundary = -1.0 + mi.Float(c[a] + mi.Int32(d[a] > 0)) * (2.0 / res[a])
                t_axis[a] = dr.select(d[a] != 0, (boundary - p[a]) / d[a], dr.inf)
            axis = dr.select((t_axis.x <= t_axis.y) & (t_axis.x <= t_axis.z), 0,
                             dr.select(t_axis.y <= t_axis.z, 1, 2))
            t = dr.maximum(dr.minimum(dr.minimum(t_axis.x, t_axis.y), t_axis.z), 0.0)
            nxt = mi.Vector3i(c)
            inside = mi.Bool(True)
            for a in range(3):
                nxt[a] = dr.select(axis == a, c[a] + dr.select(d[a] > 0, 1, -1), c[a])
                inside &= (nxt[a] >= 0) & (nxt[a] < res[a])
            n1 = dr.gather(mi.Float, table, linear(c))
            n2 = dr.gather(mi.Float, table, linear(dr.select(inside, nxt, c)))
            new_d = mi.Vector3f(d)
            tir = mi.Bool(False)
            for a in range(3):
                d_a, tir_a = _refract_axis(d, a, n1, n2)
                new_d = dr.select(axis == a, d_a, new_d)
                tir |= (axis == a) & tir_a
            p = dr.fma(d, t, p)
            c = dr.select(tir, c, nxt)
            return p, new_d, c, steps + mi.UInt32(inside), inside

        state = dr.while_loop((p, d, c, steps, alive), lambda *s: s[-1], body)
        result["steps"] = state[3]
        dr.eval(result["steps"])

    timing = time_call(run, repeats=REPEATS)
    return int(dr.sum(result["steps"])[0]) / timing.median_s


def grid64_scene(resolution=64):
    """A cube [-1, 1]³ of a 64³ index grid in which every cell face changes the index."""
    k, j, i = np.meshgrid(*(np.arange(resolution),) * 3, indexing="ij")
    values = 1.0 + 0.01 * (i + 2 * j + 3 * k) / (6.0 * resolution) + 0.002 * ((i + j + k) % 2)
    box = {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "medium"}}
    scene = mi.load_dict({"type": "scene",
                          "medium": {"type": "nlvrl_nonlinear", "sigma_t": 0.0, "ior_type": "grid",
                                     "ior_grid": mi.TensorXf(values.astype(np.float32)),
                                     "bbox_min": [-1, -1, -1], "bbox_max": [1, 1, 1]},
                          "boundary": box})
    return scene, values


def _render_time(scene, integrator, spp):
    def run():
        dr.eval(mi.render(scene, integrator=integrator, spp=spp, seed=1))
    return time_call(run, repeats=3)


def _camera_rays(scene):
    """One camera ray per pixel centre of the scene's sensor."""
    sensor = scene.sensors()[0]
    width, height = sensor.film().crop_size()
    index = dr.arange(mi.UInt32, width * height)
    uv = mi.Point2f((mi.Float(index % width) + 0.5) / width, (mi.Float(index // width) + 0.5) / height)
    rays, _ = sensor.sample_ray(0.0, 0.5, uv, mi.Point2f(0.5, 0.5))
    return rays


def _first_surface(event, state, sampler):
    state.faces += mi.UInt32(event.kind == marcher.FACE)
    return state, event.direction, (event.kind == marcher.FACE) | (event.kind == marcher.PASS)


def _camera_time(scene):
    """Time to march one camera ray per pixel to its first non-null surface (no scattering)."""
    medium = scene_medium(scene)
    rays = _camera_rays(scene)
    width = dr.width(rays.o)
    sampler = mi.load_dict({"type": "independent"})
    result = {}

    def run():
        sampler.seed(0, width)
        state, _ = marcher.march(scene, medium, rays.o, rays.d, dr.zeros(mi.Bool, width), sampler,
                                 _first_surface, FaceCount(dr.zeros(mi.UInt32, width)), sample_scattering=False,
                                 report_faces=True)
        result["faces"] = state.faces
        dr.eval(state.faces)
    return time_call(run, repeats=REPEATS), int(dr.sum(result["faces"])[0])


@benchmark("marcher")
def marcher_benchmarks():
    # Layered field: the laser tank with σt = 0.
    scene = mi.load_dict(scenes.laser(resolution=(8, 8), medium={"sigma_t": 0.0}))
    field = scene_medium(scene).field
    box_min, box_max = scenes.LASER_BOX
    origins, directions = _random_rays(box_min, box_max, RAYS)
    rate, faces, timing = _face_rate(scene, origins, directions)
    bare = _bare_layered_rate(field.values_np, box_min[1], box_max[1], box_max[0], RAYS)
    yield Figure("marcher.layered_steps", rate / 1e6, "M steps/s", "docs/design.md §3 bare layered loop (published)",
                 DESIGN_LAYERED_STEPS / 1e6,
                 {"faces": faces, "rays": RAYS, "compile_s": timing.compile_s,
                  "bare_loop_same_run": bare / 1e6, "ratio_to_bare_same_run": rate / bare})

    # 64³ grid, every face an index change.
    scene, values = grid64_scene()
    origins, directions = _random_rays([-1, -1, -1], [1, 1, 1], RAYS)
    rate, faces, timing = _face_rate(scene, origins, directions)
    bare = _bare_grid_rate(values, RAYS)
    yield Figure("marcher.grid64_steps", rate / 1e6, "M steps/s", "docs/design.md §3 64³ grid loop (published)",
                 DESIGN_GRID64_STEPS / 1e6,
                 {"faces": faces, "rays": RAYS, "compile_s": timing.compile_s,
                  "bare_loop_same_run": bare / 1e6, "ratio_to_bare_same_run": rate / bare})

    # Constant-index Cornell box: nlvrl_volpath against Mitsuba's volpath.
    spp = 16
    scene = mi.load_dict(scenes.cornell(resolution=(64, 64), spp=spp, nonlinear=False))
    ours = _render_time(scene, mi.load_dict({"type": "nlvrl_volpath", "max_depth": 64}), spp)
    theirs = _render_time(scene, mi.load_dict({"type": "volpath", "max_depth": 64}), spp)
    yield Figure("volpath.constant_vs_mitsuba", ours.median_s, "s", "Mitsuba volpath, same scene and spp (same run)",
                 theirs.median_s, {"resolution": [64, 64], "spp": spp, "compile_s": ours.compile_s})

    # Curved against straight camera rays in the laser tank.
    curved_scene = mi.load_dict(scenes.laser(resolution=(128, 128)))
    straight_scene = mi.load_dict(scenes.laser(resolution=(128, 128), nonlinear=False))
    (curved, faces), (straight, _) = _camera_time(curved_scene), _camera_time(straight_scene)
    yield Figure("laser.curved_vs_straight_camera", curved.median_s, "s",
                 "the same camera rays with a constant index (same run)", straight.median_s,
                 {"resolution": [128, 128], "faces": faces})
    spp = 4
    integrator = mi.load_dict({"type": "nlvrl_volpath"})
    curved = _render_time(curved_scene, integrator, spp)
    straight = _render_time(straight_scene, integrator, spp)
    yield Figure("laser.curved_vs_straight_volpath", curved.median_s, "s",
                 "nlvrl_volpath with a constant index (same run)", straight.median_s,
                 {"resolution": [128, 128], "spp": spp})
