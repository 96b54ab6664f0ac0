"""The seed scenes as ``mi.load_dict`` dictionaries (docs/design.md §4, thesis §9).

Each builder takes keyword overrides: ``resolution`` (width, height), ``spp``,
``medium`` (dict merged into the medium's properties: ``sigma_t``, ``albedo``,
``ior_res``, ``ior_type``...), ``nonlinear`` (False: constant index 1, the
linear case), and scene-specific ones. Units are the thesis's.

- :func:`laser`: the gradient water tank with a green laser and two mirrors.
- :func:`mirage`: a superior-mirage atmosphere lit by a procedural sky with a
  horizon, optional fog.
- :func:`cornell`: Mitsuba's Cornell box filled with a medium, a dielectric
  sphere replacing the small box.
- :func:`furnace`: a closed box with emitting floor and ceiling and mirror
  sides, filled with a non-absorbing medium, whose exact image is known under
  both radiance models (a test scene).
- :func:`furnace_in_vacuum`: the furnace's medium in vacuum, inside an
  emitting enclosure, seen from outside (a test scene: L = Le).

``SCENES`` maps names to builders (used by ``python -m nlvrl render``).
"""
import math

import numpy as np
import mitsuba as mi

MEDIUM_ID = "medium"


def _medium_ref():
    return {"type": "ref", "id": MEDIUM_ID}


def _medium(box_min, box_max, base, nonlinear, overrides):
    props = {"type": "nlvrl_nonlinear", "bbox_min": list(box_min), "bbox_max": list(box_max), **base}
    if not nonlinear:
        for key in [k for k in props if k.startswith("ior_")]:
            del props[key]
        props["ior_type"] = "constant"
    props.update(overrides or {})
    return props


def _boundary(box_min, box_max):
    """A null-BSDF cube whose interior is the medium."""
    centre = (np.asarray(box_min, float) + np.asarray(box_max, float)) / 2
    half = (np.asarray(box_max, float) - np.asarray(box_min, float)) / 2
    return {"type": "cube", "to_world": mi.ScalarTransform4f().translate(centre.tolist()).scale(half.tolist()),
            "bsdf": {"type": "null"}, "interior": _medium_ref()}


def _sensor(origin, target, up, fov, resolution, spp, fov_axis="x"):
    width, height = _check_resolution(resolution)
    spp = int(spp)
    if spp < 1:
        raise ValueError(f"spp: samples per pixel must be >= 1, got {spp}")
    return {"type": "perspective", "fov": float(fov), "fov_axis": fov_axis,
            "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=target, up=up),
            "sampler": {"type": "independent", "sample_count": spp},
            "film": {"type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"}}


def _check_resolution(resolution):
    try:
        width, height = (int(v) for v in resolution)
    except (TypeError, ValueError):
        raise ValueError(f"resolution: expected (width, height), got {resolution!r}") from None
    if width < 1 or height < 1:
        raise ValueError(f"resolution: width and height must be >= 1, got {width}x{height}")
    return width, height


LASER_BOX = ((-400.0, -150.0, -400.0), (400.0, 150.0, 400.0))


def laser(resolution=(256, 256), spp=1, nonlinear=True, medium=None, laser_power=2.0e6, wavelength=532.0):
    """The thesis's laser tank: index 1.0 (bottom) to 0.95 (top) in 640 layers.

    The laser enters through x = −400 at y ≈ 109 heading slightly down, bends
    downwards, reflects off the mirror floor and the mirror wall at x ≈ 400.
    """
    box_min, box_max = LASER_BOX
    base = {"sigma_t": 0.05, "scale": 0.05, "albedo": 0.25,
            "ior_bottom": 1.0, "ior_top": 0.95, "ior_res": 640, "ior_axis": "y"}
    mirror = {"type": "conductor", "material": "none"}
    return {
        "type": "scene",
        MEDIUM_ID: _medium(box_min, box_max, base, nonlinear, medium),
        "boundary": _boundary(box_min, box_max),
        "mirror-floor": {"type": "rectangle", "bsdf": mirror, "exterior": _medium_ref(), "interior": _medium_ref(),
                         "to_world": mi.ScalarTransform4f().translate([0, -149.1, 0]).rotate([1, 0, 0], -90).scale(400)},
        "mirror-wall": {"type": "rectangle", "bsdf": mirror, "exterior": _medium_ref(), "interior": _medium_ref(),
                        # 400 wide as the thesis's, but kept inside the 300-unit-tall box: the
                        # part above it would count as in the medium (both sides are).
                        "to_world": mi.ScalarTransform4f().translate([399.9, 0, 0]).rotate([0, 1, 0], -90)
                        .scale([200, 149.9, 1])},
        "laser": {"type": "nlvrl_laser", "origin": [-810.0, 154.9, -149.9], "direction": [0.9, -0.1, 0.0],
                  "power": float(laser_power), "wavelength": float(wavelength)},
        "sensor": _sensor([0, 0, -800], [0, 0, 0], [0, 1, 0], 39.0, resolution, spp),
    }


MIRAGE_BOX = ((-500.0, -250.0, -500.0), (500.0, 250.0, 500.0))


def sky_bitmap(width=512, height=256, seed=7):
    """A procedural equirectangular sky: blue gradient above a ridge of hills
    just above the horizon, dark ground below. Deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    phi = np.linspace(0, 2 * np.pi, width, endpoint=False)
    elevation = np.pi / 2 - (np.arange(height) + 0.5) / height * np.pi  # top row looks up
    # Ridge height in radians: a few random harmonics, 0.5°–3° above the horizon,
    # and sharp peaks every 15° of azimuth (a mirage's inversion shows on them).
    ridge = np.full(width, 0.03)
    for k in range(1, 9):
        ridge += 0.012 / k * np.sin(k * phi + rng.uniform(0, 2 * np.pi))
    ridge = np.clip(ridge, np.radians(0.5), np.radians(2.0))
    for centre in np.arange(24) * 2 * np.pi / 24 + rng.uniform(0, 0.2, 24):
        offset = np.angle(np.exp(1j * (phi - centre)))  # wrapped to [-π, π)
        peak = rng.uniform(np.radians(2.2), np.radians(3.0)) - np.abs(offset) * rng.uniform(0.3, 0.8)
        ridge = np.maximum(ridge, peak)
    el = elevation[:, None]
    sky = np.stack([0.25 + 0.35 * (1 - np.clip(el, 0, 1)), 0.45 + 0.3 * (1 - np.clip(el, 0, 1)),
                    np.full_like(el, 0.95)], -1) * np.ones((1, width, 1))
    hills = np.array([0.08, 0.12, 0.06])
    ground = np.array([0.18, 0.14, 0.10])
    image = np.where((el > ridge[None, :])[..., None], sky, np.where((el > 0)[..., None], hills, ground))
    return mi.Bitmap(image.astype(np.float32))


MIRAGE_PROFILES = ("linear", "inferior")


def inferior_mirage_profile(resolution=2400, layer_height=-3.0, thickness=1.0, contrast=0.003, box=MIRAGE_BOX):
    """Per-layer indices of a hot layer under the mirage camera (numpy, bottom to top).

    n(y) = 1 + contrast·(1 + tanh((y − layer_height)/thickness))/2: air of index
    1 below ``layer_height``, 1 + contrast above, a smooth step ``thickness``
    thick in between. Rays that look down at less than about
    sqrt(2·contrast) rad (4.4° for 0.003) turn back up in the step, so the
    sky and the ridge just above the horizon appear again, upside down, just
    below it: an inferior mirage, the "wet road" of hot days.
    """
    (_, y_min, _), (_, y_max, _) = box
    heights = y_min + (np.arange(resolution) + 0.5) * (y_max - y_min) / resolution
    return 1.0 + contrast * 0.5 * (1.0 + np.tanh((heights - layer_height) / thickness))


def mirage(resolution=(1024, 512), spp=16, nonlinear=True, medium=None, fog=False, sky_scale=1.0, profile="linear"):
    """The mirage atmosphere over a procedural sky with a ridge 0.5°–3° above the horizon.

    ``profile`` chooses the index in the 2400 layers:

    - ``"linear"`` (the thesis's): 1.03 at the bottom to 1.0 at the top. Every
      ray curves down with the same curvature (dn/dy is constant), so camera
      elevations map to sky elevations monotonically: the horizon looms
      (rises by about 3.4° across the 1000-unit box, more towards the image
      sides, where rays travel further) but nothing is inverted.
    - ``"inferior"``: :func:`inferior_mirage_profile`, a thin hot layer 3 units
      below the camera. Rays looking down turn back up in it, and an inverted
      copy of the sky and of the ridge appears below the horizon.

    An index that falls with height (a temperature inversion, the superior
    mirage) also turns rays back, but downwards: with a sky at infinity
    those rays see the ground, so it cannot show an inverted ridge.

    ``fog=False`` gives a clear atmosphere (σt = 0: pure refraction); ``fog=True``
    the thesis's thin fog (σt = 0.002, albedo 0.9). The sky bitmap has
    0.18° rows, fine enough to resolve the ridge.
    """
    if profile not in MIRAGE_PROFILES:
        raise ValueError(f"profile: unknown mirage profile {profile!r}; known: {', '.join(MIRAGE_PROFILES)}")
    box_min, box_max = MIRAGE_BOX
    base = {"sigma_t": 0.002 if fog else 0.0, "albedo": 0.9, "ior_axis": "y"}
    if profile == "linear":
        base.update({"ior_bottom": 1.03, "ior_top": 1.0, "ior_res": 2400})
    else:
        base["ior_values"] = mi.TensorXf(inferior_mirage_profile().astype(np.float32))
    return {
        "type": "scene",
        MEDIUM_ID: _medium(box_min, box_max, base, nonlinear, medium),
        "boundary": _boundary(box_min, box_max),
        "sky": {"type": "envmap", "bitmap": sky_bitmap(2048, 1024), "scale": float(sky_scale)},
        "sensor": _sensor([0, 0.01, -500.1], [0, 0.01, 0], [0, 1, 0], 40.0, resolution, spp),
    }


CORNELL_SIGMA_T = 0.0055 * 545.0 / 2.0  # the thesis's optical depth on Mitsuba's 2-unit box


def cornell(resolution=(256, 256), spp=16, nonlinear=True, medium=None, sphere=True):
    """Mitsuba's Cornell box filled with a medium (σt·size as the thesis's
    0.0055 per unit on a 545-unit box, albedo 0.7), index 1.0 (bottom) to 0.75
    (top) in 320 layers, and a dielectric sphere in place of the small box."""
    box = mi.cornell_box()
    eps = 1e-3
    box_min, box_max = (-1.0 - eps, -1.0 - eps, -1.0 - eps), (1.0 + eps, 1.0 + eps, 1.0 + eps)
    base = {"sigma_t": CORNELL_SIGMA_T, "albedo": 0.7,
            "ior_bottom": 1.0, "ior_top": 0.75, "ior_res": 320, "ior_axis": "y"}
    scene = {"type": "scene", MEDIUM_ID: _medium(box_min, box_max, base, nonlinear, medium),
             "boundary": _boundary(box_min, box_max)}
    for key, value in box.items():
        if key in ("type", "integrator", "sensor"):
            continue
        if isinstance(value, dict) and value.get("type") in ("rectangle", "cube"):
            value = {**value, "exterior": _medium_ref()}
        scene[key] = value
    if sphere:
        del scene["small-box"]
        scene["glass-sphere"] = {"type": "sphere", "center": [0.335, -0.68, 0.38], "radius": 0.32,
                                 "bsdf": {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0},
                                 "exterior": _medium_ref()}
    sensor = box["sensor"]
    scene["sensor"] = {**_sensor([0, 0, 3.9], [0, 0, 0], [0, 1, 0], sensor["fov"], resolution, spp, "smaller"),
                       "to_world": sensor["to_world"]}
    return scene


FURNACE_BOX = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
FURNACE_SIGMA_T = 0.75  # the cube's side is 1.5 mean free paths
FURNACE_FIELDS = ("constant", "layered", "grid", "smooth")
FURNACE_WALL_INDEX = 1.1        # n_e: the index at the emitting walls (not for ``constant``)
FURNACE_CONSTANT_INDEX = 1.2
FURNACE_CAMERA = (0.13, 0.07, 0.41)


def _furnace_field(field):
    """The medium properties of one furnace field: index FURNACE_WALL_INDEX in the
    cells (or at the grid corners) on the walls y = ±1, higher inside."""
    def bump(y, x):
        return (1.0 - y * y) * (1.0 + 0.2 * x)

    if field == "constant":
        return {"ior_type": "constant", "ior": FURNACE_CONSTANT_INDEX}
    if field == "layered":
        centres = (np.arange(64) + 0.5) / 32.0 - 1.0
        values = FURNACE_WALL_INDEX + 0.25 * (1.0 - centres ** 2)
        values[[0, -1]] = FURNACE_WALL_INDEX
        return {"ior_values": mi.TensorXf(values.astype(np.float32)), "ior_axis": "y"}
    if field == "grid":
        z, y, x = np.meshgrid(*((np.arange(res) + 0.5) / (res / 2) - 1.0 for res in (6, 16, 6)), indexing="ij")
        values = FURNACE_WALL_INDEX + 0.25 * bump(y, x) * (1.0 + 0.1 * z)
        values[:, [0, -1], :] = FURNACE_WALL_INDEX
        return {"ior_type": "grid", "ior_grid": mi.TensorXf(values.astype(np.float32))}
    z, y, x = np.meshgrid(*(np.linspace(-1.0, 1.0, res) for res in (5, 9, 5)), indexing="ij")
    n2 = FURNACE_WALL_INDEX ** 2 + 0.5 * bump(y, x)
    return {"ior_type": "smooth", "ior_n2_grid": mi.TensorXf(n2.astype(np.float32))}


def _furnace_wall(translate, axis, angle, bsdf, emitter=None, half_side=1.0, exterior=MEDIUM_ID):
    """A square wall of side 2·``half_side``, its normal (the side it faces) into the box; a
    little larger than the box so that the walls leave no crack at the edges. Its side facing
    the box lies in the medium ``exterior`` (None: in vacuum)."""
    size = 1.001 * half_side
    wall = {"type": "rectangle", "bsdf": bsdf,
            "to_world": mi.ScalarTransform4f().translate(translate).rotate(axis, angle).scale([size, size, 1.0])}
    if exterior is not None:
        wall["exterior"] = _medium_ref()
    if emitter is not None:
        wall["emitter"] = emitter
    return wall


def _checked_wall_radiance(wall_radiance, field):
    """The furnace builders' checks: a finite, positive ``wall_radiance`` and a known ``field``."""
    wall_radiance = float(wall_radiance)
    if not (math.isfinite(wall_radiance) and wall_radiance > 0):
        raise ValueError(f"wall_radiance: the furnace walls' radiance must be finite and > 0, got {wall_radiance}")
    if field not in FURNACE_FIELDS:
        raise ValueError(f"field: unknown furnace field {field!r}; known: {', '.join(FURNACE_FIELDS)}")
    return wall_radiance


def furnace(resolution=(16, 16), spp=4, nonlinear=True, medium=None, wall_radiance=1.0, field="layered"):
    """A furnace: the closed box [-1, 1]³ filled with a medium of albedo 1 (no
    absorption), σt = 0.75 (the side is 1.5 mean free paths), isotropic phase
    function. Its floor and ceiling emit ``wall_radiance`` Le inwards and reflect
    nothing (black); its four side walls are perfect mirrors. The camera
    (perspective, fov 45°, ``resolution`` 16×16 and ``spp`` 4 by default) sits
    inside, in the medium, at FURNACE_CAMERA, looking along −z at a mirror.

    ``field`` is the index field, one of each type:
    - ``constant``: index 1.2;
    - ``layered``: 64 layers along y, 1.35 in the middle;
    - ``grid``: 6×16×6 cells, varying in x, y and z;
    - ``smooth``: n² trilinear on 5×9×5 corners.
    The three varying fields have index n_e = 1.1 on the floor and ceiling.
    ``nonlinear=False`` gives the constant index 1.

    Exact answer: in every pixel, L = Le·n(camera)²/n_e² under the ``basic``
    radiance model (the default) and L = Le under ``plain``.
    - Under ``basic`` the radiance over n² is conserved along rays: through the
      index faces and the curved steps, at the lossless mirrors, and by
      scattering without absorption. The walls give Le/n_e² on both of them.
      So Le/n_e² is the equilibrium everywhere, and L = Le·n²/n_e².
    - Under ``plain`` every path ends on a wall of radiance Le.
    There is no null boundary: nothing lies between the walls and the medium.
    """
    wall_radiance = _checked_wall_radiance(wall_radiance, field)
    box_min, box_max = FURNACE_BOX
    base = {"sigma_t": FURNACE_SIGMA_T, "albedo": 1.0, **_furnace_field(field)}
    black = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}
    mirror = {"type": "conductor", "material": "none"}
    emitter = {"type": "area", "radiance": {"type": "rgb", "value": [wall_radiance] * 3}}
    target = [FURNACE_CAMERA[0], FURNACE_CAMERA[1], -1.0]
    return {
        "type": "scene",
        MEDIUM_ID: _medium(box_min, box_max, base, nonlinear, medium),
        "ceiling": _furnace_wall([0, 1, 0], [1, 0, 0], 90, black, emitter),
        "floor": _furnace_wall([0, -1, 0], [1, 0, 0], -90, black, emitter),
        "left": _furnace_wall([-1, 0, 0], [0, 1, 0], 90, mirror),
        "right": _furnace_wall([1, 0, 0], [0, 1, 0], -90, mirror),
        "back": _furnace_wall([0, 0, -1], [0, 1, 0], 0, mirror),
        "front": _furnace_wall([0, 0, 1], [0, 1, 0], 180, mirror),
        "sensor": {**_sensor(list(FURNACE_CAMERA), target, [0, 1, 0], 45.0, resolution, spp),
                   "medium": _medium_ref()},
    }


VACUUM_FURNACE_ENCLOSURE = 2.0              # the emitting enclosure's half side
VACUUM_FURNACE_CAMERA = (0.13, 0.07, 1.8)   # outside the medium, in vacuum


def furnace_in_vacuum(resolution=(16, 16), spp=4, nonlinear=True, medium=None, wall_radiance=1.0,
                      field="layered"):
    """A furnace whose medium sits in vacuum: the medium of :func:`furnace` (the
    box [-1, 1]³, albedo 1, the same ``field``), bounded by a null surface, inside
    the closed box [-2, 2]³ whose six black walls all emit ``wall_radiance`` Le
    inwards. The camera (fov 45°, looking along −z) sits outside the medium, in
    vacuum, at VACUUM_FURNACE_CAMERA; every pixel sees through the medium.

    Exact answer: L = Le in every pixel, under both radiance models.
    - Under ``basic`` the radiance over n² is conserved along every ray, across
      the medium's null boundary included (as at a refracting interface, where
      L/n² is what passes). The walls give Le/1² = Le, so Le is the equilibrium
      basic radiance everywhere and the camera, at index 1, sees Le.
    - Under ``plain`` every path ends on a wall of radiance Le.
    Unlike :func:`furnace`, paths cross the medium's boundary, in and out at
    different indices: the weights of the index at the boundary are tested here.
    """
    wall_radiance = _checked_wall_radiance(wall_radiance, field)
    box_min, box_max = FURNACE_BOX
    base = {"sigma_t": FURNACE_SIGMA_T, "albedo": 1.0, **_furnace_field(field)}
    black = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}
    emitter = {"type": "area", "radiance": {"type": "rgb", "value": [wall_radiance] * 3}}
    h = VACUUM_FURNACE_ENCLOSURE
    walls = {"ceiling": ([0, h, 0], [1, 0, 0], 90), "floor": ([0, -h, 0], [1, 0, 0], -90),
             "left": ([-h, 0, 0], [0, 1, 0], 90), "right": ([h, 0, 0], [0, 1, 0], -90),
             "back": ([0, 0, -h], [0, 1, 0], 0), "front": ([0, 0, h], [0, 1, 0], 180)}
    scene = {"type": "scene", MEDIUM_ID: _medium(box_min, box_max, base, nonlinear, medium),
             "boundary": _boundary(box_min, box_max)}
    for name, (translate, axis, angle) in walls.items():
        scene[name] = _furnace_wall(translate, axis, angle, black, emitter, half_side=h, exterior=None)
    target = [VACUUM_FURNACE_CAMERA[0], VACUUM_FURNACE_CAMERA[1], -1.0]
    scene["sensor"] = _sensor(list(VACUUM_FURNACE_CAMERA), target, [0, 1, 0], 45.0, resolution, spp)
    return scene


SCENES = {"laser": laser, "mirage": mirage, "cornell": cornell, "furnace": furnace,
          "furnace_in_vacuum": furnace_in_vacuum}


def build(name, **overrides):
    """The dictionary of scene ``name`` with ``overrides`` (see each builder)."""
    if name not in SCENES:
        raise ValueError(f"scene: unknown scene {name!r}; known: {', '.join(SCENES)}")
    return SCENES[name](**overrides)
