"""Property readers of nlvrl's integrators: depths, counts, radii, the components
and the photon parameters that ``nlvrl_vpm`` and ``nlvrl_vrl`` share (their
``memory_limit`` included, :mod:`nlvrl.memory`).

Every reader raises a ValueError that names the property and the allowed range.
"""
import dataclasses

import drjit as dr

from nlvrl import memory
from nlvrl.integrators.photons import DEPTH_CAP, RR_DEPTH, PhotonTargets
from nlvrl.params import read_choice, read_float, read_integer

CAMERA_RAYS = ("curved", "linear")
RADIUS_UNITS = ("relative", "absolute")
#: What :func:`read_depth` returns for -1.
UNBOUNDED = 2**31 - 1
#: The camera paths' specular bounces where ``max_depth`` is -1: camera paths know no roulette,
#: and a trap of total internal reflection between mirrors would hold them to the marcher's limit.
CAMERA_DEPTH = 32


def read_depth(props, key, default):
    """An integer depth property: -1 (unbounded) or >= 1."""
    value = read_integer(props, key, default)
    if value == 0 or value < -1:
        raise ValueError(f"{key}: must be -1 (unbounded) or >= 1, got {value}")
    return UNBOUNDED if value == -1 else value


def read_positive_int(props, key, default):
    return read_integer(props, key, default, minimum=1)


def read_count(props, key, default):
    return read_integer(props, key, default, minimum=0)


def read_radius(props, key, default):
    return read_float(props, key, default, minimum=0.0, exclusive_minimum=True)


@dataclasses.dataclass(frozen=True)
class Components:
    """Which part of the light an integrator renders (its ``components`` property).

    ``all`` = ``volume`` + ``surface``; ``volume`` = ``single`` + ``multiple``;
    ``surface`` is the light reaching the camera from surfaces, and directly seen
    emitters.
    """
    name: str = "all"

    NAMES = ("all", "volume", "single", "multiple", "surface")

    @classmethod
    def from_props(cls, props):
        return cls(read_choice(props, "components", "all", cls.NAMES))

    @property
    def volume(self):
        """Light scattered on the camera ray."""
        return self.name in ("all", "volume", "single", "multiple")

    @property
    def surface(self):
        """Light from surfaces and directly seen emitters."""
        return self.name in ("all", "surface")

    @property
    def volume_only(self):
        """A volume component alone: it cannot be rendered without a medium."""
        return self.name in ("volume", "single", "multiple")

    def volume_photons(self, has_medium):
        """Whether the volume photons are used. ``all`` in a scene without a medium is its
        surface part; a volume component there is the photon pass's to refuse."""
        return self.volume_only or (self.name == "all" and has_medium)


@dataclasses.dataclass(frozen=True)
class PhotonSettings:
    """The photon parameters of ``nlvrl_vpm`` and ``nlvrl_vrl`` (their parameter tables)."""
    volume_photons: int
    global_photons: int
    caustic_photons: int
    volume_radius: float
    surface_radius: float
    radius_units: str
    components: Components
    camera_rays: str
    max_depth: int              # the property: photon path vertices, camera specular bounces
    rr_depth: int               # the photon path vertex from which Russian roulette may end it
    seed: int
    memory_limit: object        # bytes, or None (nlvrl.memory.limit_bytes)

    @classmethod
    def from_props(cls, props):
        return cls(volume_photons=read_count(props, "volume_photons", 100_000),
                   global_photons=read_count(props, "global_photons", 100_000),
                   caustic_photons=read_count(props, "caustic_photons", 10_000),
                   volume_radius=read_radius(props, "volume_radius", 0.005),
                   surface_radius=read_radius(props, "surface_radius", 0.01),
                   radius_units=read_choice(props, "radius_units", "relative", RADIUS_UNITS),
                   components=Components.from_props(props),
                   camera_rays=read_choice(props, "camera_rays", "curved", CAMERA_RAYS),
                   max_depth=read_depth(props, "max_depth", -1),
                   rr_depth=read_positive_int(props, "rr_depth", RR_DEPTH),
                   seed=read_count(props, "seed", 0),
                   memory_limit=memory.read_limit(props))

    def targets(self, has_medium, volume=True, vrls=0, indirect_beams=0, vrl_tolerance=None):
        """The :class:`~nlvrl.integrators.photons.PhotonTargets` of these settings; ``volume``
        False leaves the volume photons out, ``vrls`` and ``indirect_beams`` ask for that many."""
        uses_volume = volume and self.components.volume_photons(has_medium)
        uses_surface = self.components.surface
        return PhotonTargets(volume=self.volume_photons if uses_volume else 0,
                             global_surface=self.global_photons if uses_surface else 0,
                             caustic_surface=self.caustic_photons if uses_surface else 0,
                             vrls=vrls, indirect_beams=indirect_beams, vrl_tolerance=vrl_tolerance,
                             max_depth=min(self.max_depth, DEPTH_CAP), rr_depth=min(self.rr_depth, DEPTH_CAP),
                             seed=self.seed, memory_limit=self.memory_limit)

    @property
    def camera_depth(self):
        """The camera paths' most specular bounces: ``max_depth``, or CAMERA_DEPTH where it is -1."""
        return CAMERA_DEPTH if self.max_depth == UNBOUNDED else self.max_depth

    def radii(self, scene):
        """(volume, surface) radius in scene units."""
        return (scene_radius(scene, self.volume_radius, self.radius_units),
                scene_radius(scene, self.surface_radius, self.radius_units))


def scene_radius(scene, value, units):
    """``value`` in scene units: itself (``absolute``) or times the scene's bounding-box diagonal."""
    if units == "absolute":
        return value
    box = scene.bbox()
    return value * float(dr.norm(box.max - box.min))
