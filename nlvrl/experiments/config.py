"""Typed experiment configuration: methods, references, presets, sweep points.

An experiment is data. A :class:`Method` names one estimator configuration
(integrator plugin and the properties that make it, e.g. "VRL SLC 10" is
``nlvrl_vrl`` with ``lightcut='stochastic', max_leaves=10``); an
:class:`Experiment` says which scene, which methods, which counts and spp to
sweep and how the reference is made. :meth:`Experiment.points` expands it
into :class:`Point` objects, one per render, each fully resolved (the exact
``mi.load_dict`` dictionary of its integrator) and with a stable
:meth:`Point.key` that ``--resume`` matches finished rows by.

Presets derive from each other with :func:`dataclasses.replace`
(``QUICK = replace(DEFAULT, ...)``, ``DEFAULT = replace(FULL, ...)``), so a
preset states only what it changes. Nothing here mutates a value it was given.

Integrator dictionaries are built in layers, later ones winning:

1. ``Experiment.plugin_params[plugin]``: the scene's settings for that plugin
   (radii, components, ``max_depth``, fixed photon counts);
2. ``Method.integrator``: what makes the method (``lightcut``, ``query``, ...);
3. the sweep: ``Method.count_param`` set to the count, ``camera_rays`` (when
   ``Method.camera_rays_param``) and ``seed`` (when ``Method.seeded``).

A user's experiment file (a ``.py`` defining ``PRESETS``) is loaded by
:func:`load_experiment_file`, which names the file and what is wrong with it
(:class:`ExperimentFileError`).
"""
import dataclasses
import hashlib
import importlib.util
import json
import pathlib
import traceback
from typing import Mapping, Optional

from nlvrl.media.radiance import RADIANCE_MODELS

CAMERA_RAYS = ("linear", "curved")

# The seed offset of references: their noise must be independent of the points'.
# Small, so that offset seeds stay within the 32-bit seeds the integrators take.
REFERENCE_SEED_OFFSET = 1009


def canonical_json(value):
    """JSON with sorted keys and no whitespace: equal values, equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def geometric(first, last, factor=2):
    """``first, first·factor, ...`` up to and including ``last`` (integers)."""
    if first < 1 or last < first or factor <= 1:
        raise ValueError(f"geometric: need 1 <= first <= last and factor > 1, got {first}, {last}, {factor}")
    values = []
    value = first
    while value < last:
        values.append(int(value))
        value *= factor
    values.append(int(last))
    return tuple(values)


@dataclasses.dataclass(frozen=True)
class Method:
    """One estimator configuration, swept over a count or over spp."""

    name: str
    """Command-line name (``--methods``) and file-name part, e.g. ``vrl_slc10``."""
    label: str
    """Name in charts and tables, e.g. ``VRL SLC 10``."""
    integrator: Mapping
    """Plugin dictionary without the swept values: ``{'type': 'nlvrl_vrl', 'lightcut': ...}``."""
    count_param: Optional[str] = None
    """Integrator property set to the swept count (``vrl_count``, ``volume_photons``);
    None: the method is swept over ``Experiment.spp_values`` instead."""
    camera_rays: tuple = ("curved",)
    """Camera-ray models to run (``linear``, ``curved``)."""
    camera_rays_param: bool = True
    """Whether the integrator takes a ``camera_rays`` property (False: always curved)."""
    seeded: bool = True
    """Whether the integrator takes a ``seed`` property for its pre-pass."""

    def __post_init__(self):
        if "type" not in self.integrator:
            raise ValueError(f"method {self.name!r}: integrator needs a 'type'")
        unknown = [mode for mode in self.camera_rays if mode not in CAMERA_RAYS]
        if unknown or not self.camera_rays:
            raise ValueError(f"method {self.name!r}: camera_rays must be a non-empty subset of "
                             f"{CAMERA_RAYS}, got {self.camera_rays}")
        if not self.camera_rays_param and self.camera_rays != ("curved",):
            raise ValueError(f"method {self.name!r}: without a camera_rays property rays are curved")

    @property
    def plugin(self):
        """The Mitsuba plugin name, e.g. ``nlvrl_vrl``."""
        return self.integrator["type"]


@dataclasses.dataclass(frozen=True)
class Reference:
    """How the reference image of a scene is made (one candidate)."""

    method: Method
    """The estimator; its ``camera_rays`` are ignored (see ``camera_rays`` and ``Experiment.reference_for``)."""
    spp: int
    """Samples per pixel."""
    count: Optional[int] = None
    """The method's count; None: ``count_factor`` × the largest count the experiment sweeps for it."""
    count_factor: int = 1
    """See ``count``: a reference should be more converged than every point."""
    per_camera_rays: Mapping = dataclasses.field(default_factory=dict)
    """Extra integrator properties per camera-ray model, e.g. ``{'curved': {'query': 'atomic'}}``."""
    note: str = ""
    """Why this reference (printed and written to summary.md)."""
    camera_rays: tuple = CAMERA_RAYS
    """The camera-ray models it makes references for; a model it does not serve takes the next
    candidate that does (the light tracer serves linear camera rays only, for now)."""
    parts: int = 2
    """Independent renders (other seeds, each with the full count and spp / parts) whose mean is the
    reference; their spread measures its own noise, and an interrupted reference keeps its finished parts."""

    def __post_init__(self):
        unknown = [mode for mode in self.camera_rays if mode not in CAMERA_RAYS]
        if unknown or not self.camera_rays:
            raise ValueError(f"reference {self.method.name!r}: camera_rays must be a non-empty subset of "
                             f"{CAMERA_RAYS}, got {self.camera_rays}")
        if self.parts < 2:
            raise ValueError(f"reference {self.method.name!r}: parts must be at least 2 (its noise is "
                             f"measured from their spread), got {self.parts}")


@dataclasses.dataclass(frozen=True)
class SppStudy:
    """An error-vs-spp sweep at one count (the thesis's SLC convergence, Fig. 15)."""

    methods: tuple
    """Names of methods in ``Experiment.methods`` to sweep."""
    count: int
    """Their count (VRLs or photons)."""
    spp_values: tuple
    """Samples per pixel."""
    camera_rays: str = "curved"


@dataclasses.dataclass(frozen=True)
class BiasCheck:
    """More seeds of one method at one count, so that its bias against the reference (the image
    mean's) has a standard error and a z: one render's image mean does not say how noisy it is."""

    method: str
    """Name of a method in ``Experiment.methods``."""
    camera_rays: str = "linear"
    seeds: int = 4
    """Renders in all (the sweep's own point, at the experiment's seed, is the first), >= 2."""
    count: Optional[int] = None
    """Its count; None: the largest the experiment sweeps for it."""

    def __post_init__(self):
        if self.camera_rays not in CAMERA_RAYS:
            raise ValueError(f"bias check: camera_rays must be one of {CAMERA_RAYS}, got {self.camera_rays!r}")
        if int(self.seeds) != self.seeds or self.seeds < 2:
            raise ValueError(f"bias check: seeds must be an integer >= 2 (their spread is its noise), "
                             f"got {self.seeds}")


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A sweep over methods, counts and spp in one scene, against one reference."""

    name: str
    """Experiment name: the default output folder is ``results/<name>``."""
    scene: str
    """Builder in ``nlvrl.scenes.SCENES``."""
    resolution: tuple
    """Film (width, height) of every render."""
    methods: tuple
    """The :class:`Method` objects to sweep."""
    references: tuple
    """:class:`Reference` candidates, best first: per camera-ray model, the first that serves it and
    whose plugin is registered is used."""
    scene_overrides: Mapping = dataclasses.field(default_factory=dict)
    """Keyword arguments of the scene builder besides resolution and spp."""
    plugin_params: Mapping = dataclasses.field(default_factory=dict)
    """Per plugin name, properties every method of that plugin gets."""
    counts: Mapping = dataclasses.field(default_factory=dict)
    """Per count property (``vrl_count``, ``volume_photons``), the counts to sweep."""
    spp: int = 1
    """Samples per pixel of the count sweeps."""
    spp_values: tuple = (1,)
    """Samples per pixel of methods without a count (the path tracer)."""
    spp_study: Optional[SppStudy] = None
    """An error-vs-spp sweep (SLC convergence), or None."""
    bias_check: Optional[BiasCheck] = None
    """Extra seeds of one method (role ``bias``) for its bias's z in summary.md, or None."""
    seed: int = 0
    """Seed of every point (sampler and pre-pass); references add REFERENCE_SEED_OFFSET."""
    radiance: str = "basic"
    """The medium's radiance model (``basic`` or ``plain``, ``nlvrl.media.radiance``), for every
    point and the reference: it joins the scene overrides, so it is part of every key."""
    warm_up: bool = True
    """Render each series' first point once untimed, so timings exclude JIT compilation."""
    description: str = ""
    """One paragraph for summary.md: what the experiment shows."""

    def __post_init__(self):
        names = [m.name for m in self.methods]
        if len(set(names)) != len(names):
            raise ValueError(f"experiment {self.name!r}: duplicate method names in {names}")
        for method in self.methods:
            if method.count_param is not None and not self.counts.get(method.count_param):
                raise ValueError(f"experiment {self.name!r}: method {method.name!r} sweeps "
                                 f"{method.count_param!r} but counts has none")
        if self.spp_study is not None:
            missing = [n for n in self.spp_study.methods if n not in names]
            if missing:
                raise ValueError(f"experiment {self.name!r}: spp_study names unknown methods {missing}")
        if self.bias_check is not None:
            method = self.method(self.bias_check.method)
            if self.bias_check.camera_rays not in method.camera_rays or method.count_param is None:
                raise ValueError(f"experiment {self.name!r}: bias_check needs a counted method with "
                                 f"{self.bias_check.camera_rays} camera rays, got {method.name!r}")
        if not self.references:
            raise ValueError(f"experiment {self.name!r}: needs at least one reference candidate")
        if self.radiance not in RADIANCE_MODELS:
            raise ValueError(f"radiance: unknown value {self.radiance!r}; allowed: {', '.join(RADIANCE_MODELS)}")

    def method(self, name):
        """The method called ``name``; KeyError lists the known ones."""
        for method in self.methods:
            if method.name == name:
                return method
        raise KeyError(f"experiment {self.name!r} has no method {name!r}; known: "
                       f"{', '.join(m.name for m in self.methods)}")

    def point(self, method, camera_rays, count, spp, seed=None, extra=None, role="sweep"):
        """The fully resolved :class:`Point` of one render."""
        integrator = {**self.plugin_params.get(method.plugin, {}), **method.integrator}
        if method.count_param is not None:
            if count is None:
                raise ValueError(f"method {method.name!r} needs a count ({method.count_param})")
            integrator[method.count_param] = int(count)
        if method.camera_rays_param:
            integrator["camera_rays"] = camera_rays
        seed = self.seed if seed is None else seed
        if method.seeded:
            integrator["seed"] = int(seed)
        integrator.update(extra or {})
        overrides = dict(self.scene_overrides)
        overrides["medium"] = {**overrides.get("medium", {}), "radiance": self.radiance}
        return Point(experiment=self.name, scene=self.scene, scene_overrides=overrides,
                     resolution=tuple(int(v) for v in self.resolution), method=method.name,
                     label=method.label, integrator=integrator, camera_rays=camera_rays,
                     count_param=method.count_param, count=None if count is None else int(count),
                     spp=int(spp), seed=int(seed), role=role)

    def points(self):
        """Every sweep point, in render order, without duplicates (by key)."""
        points = []
        for method in self.methods:
            for mode in method.camera_rays:
                if method.count_param is None:
                    points += [self.point(method, mode, None, spp) for spp in self.spp_values]
                else:
                    points += [self.point(method, mode, count, self.spp)
                               for count in self.counts[method.count_param]]
        if self.spp_study is not None:
            study = self.spp_study
            for name in study.methods:
                method = self.method(name)
                points += [self.point(method, study.camera_rays, study.count, spp, role="spp")
                           for spp in study.spp_values]
        points += self.bias_points()[1:]
        unique = {}
        for point in points:
            unique.setdefault(point.key(), point)
        return list(unique.values())

    def bias_points(self):
        """The points of the bias check, the sweep's own first (seeds ``seed``, ``seed`` + 1, …); []
        without one."""
        check = self.bias_check
        if check is None:
            return []
        method = self.method(check.method)
        count = check.count if check.count is not None else max(self.counts[method.count_param])
        return [self.point(method, check.camera_rays, count, self.spp, seed=self.seed + k,
                           role="sweep" if k == 0 else "bias") for k in range(check.seeds)]

    def reference_for(self, candidate, camera_rays):
        """The reference :class:`Point` of ``candidate`` for points with ``camera_rays``.

        Methods without a camera-ray property (the path tracer) give one
        reference for every camera-ray model: linear-ray points are then
        measured against the curved-ray truth, their error includes the
        linear approximation.
        """
        method = candidate.method
        mode = camera_rays if method.camera_rays_param else "curved"
        count = candidate.count
        if method.count_param is not None and count is None:
            swept = self.counts.get(method.count_param)
            if not swept:
                raise ValueError(f"experiment {self.name!r}: reference {method.name!r} needs a count")
            count = candidate.count_factor * max(swept)
        return self.point(method, mode, count, candidate.spp, seed=self.seed + REFERENCE_SEED_OFFSET,
                          extra=candidate.per_camera_rays.get(mode), role="reference")

    def to_dict(self):
        """JSON-ready dictionary (the identity of an output folder)."""
        return json.loads(canonical_json(dataclasses.asdict(self)))


@dataclasses.dataclass(frozen=True)
class Point:
    """One render: scene, integrator dictionary, spp and seed, fully resolved."""

    experiment: str
    scene: str
    scene_overrides: Mapping
    resolution: tuple
    method: str
    label: str
    integrator: Mapping
    camera_rays: str
    count_param: Optional[str]
    count: Optional[int]
    spp: int
    seed: int
    role: str = "sweep"
    """``sweep``, ``spp`` (SLC convergence) or ``reference``: informative, not part of the key."""

    def key(self):
        """Stable 16-hex-digit key of what determines the image (label and role excluded)."""
        identity = {"method": self.method, "scene": self.scene, "scene_overrides": self.scene_overrides,
                    "resolution": list(self.resolution), "integrator": self.integrator,
                    "spp": self.spp, "seed": self.seed}
        return hashlib.sha1(canonical_json(identity).encode()).hexdigest()[:16]

    @property
    def plugin(self):
        return self.integrator["type"]

    @property
    def series(self):
        """Chart series name: the label, with the camera-ray model when it has one."""
        return f"{self.label} ({self.camera_rays})" if "camera_rays" in self.integrator else self.label

    @property
    def stem(self):
        """File-name stem of its render."""
        count = f"_n{self.count}" if self.count is not None else ""
        return f"{self.method}_{self.camera_rays}{count}_spp{self.spp}_{self.key()[:8]}"

    def to_dict(self):
        return {**json.loads(canonical_json(dataclasses.asdict(self))), "key": self.key()}


# The method catalogue. Scenes pick from it; their plugin_params set radii,
# components and photon budgets. VRL methods default to importance sampling
# and one query per straight camera-ray piece unless they say otherwise.
VOLPATH = Method("volpath", "Path tracer", {"type": "nlvrl_volpath"}, camera_rays_param=False, seeded=False)
VPM = Method("vpm", "VPM", {"type": "nlvrl_vpm"}, count_param="volume_photons", camera_rays=CAMERA_RAYS)
_VRL = {"type": "nlvrl_vrl", "sampling": "importance", "query": "segment"}
LIGHT_TRACER = Method("lighttrace", "Light tracer", {"type": "nlvrl_lighttrace"}, count_param="emissions",
                      camera_rays=CAMERA_RAYS)
VRL_BRUTE = Method("vrl", "VRL brute force", {**_VRL, "lightcut": "none"}, count_param="vrl_count",
                   camera_rays=CAMERA_RAYS)
VRL_LC = Method("vrl_lc", "VRL LC", {**_VRL, "lightcut": "deterministic"}, count_param="vrl_count",
                camera_rays=CAMERA_RAYS)
VRL_ALC = Method("vrl_alc", "VRL ALC", {**_VRL, "query": "atomic", "lightcut": "deterministic"},
                 count_param="vrl_count")


def vrl_slc(max_leaves, camera_rays=CAMERA_RAYS):
    """VRL stochastic lightcut with ``max_leaves`` leaf evaluations per query."""
    return Method(f"vrl_slc{max_leaves}", f"VRL SLC {max_leaves}",
                  {**_VRL, "lightcut": "stochastic", "max_leaves": int(max_leaves)},
                  count_param="vrl_count", camera_rays=camera_rays)


def vrl_salc(max_leaves):
    """Atomic (one point per curved camera ray) stochastic lightcut."""
    return Method(f"vrl_salc{max_leaves}", f"VRL SALC {max_leaves}",
                  {**_VRL, "query": "atomic", "lightcut": "stochastic", "max_leaves": int(max_leaves)},
                  count_param="vrl_count")


# ------------------------------------------------------ experiment files

class ExperimentFileError(ValueError):
    """A user's experiment file that cannot be used; the message names the file and what is wrong."""


def _failing_line(error, path):
    """The line of ``path`` where ``error`` was raised (its innermost frame in that file), or None."""
    lines = [frame.lineno for frame in traceback.extract_tb(error.__traceback__)
             if pathlib.Path(frame.filename) == path]
    return lines[-1] if lines else None


def load_experiment_file(path, preset):
    """The :class:`Experiment` at ``preset`` of the experiment file ``path``: a Python file that
    defines ``PRESETS``, a dict of preset name (``quick``, ``default``, ``full``) to Experiment.

    Raises :class:`ExperimentFileError` naming the file and what is wrong: it is
    missing or unreadable, has a syntax error, raises while it runs (the exception
    and the file's line), or its ``PRESETS`` is missing, not a dict, lacks
    ``preset`` or holds something other than an Experiment. The exception it
    wraps, if any, is its ``__cause__``.
    """
    path = pathlib.Path(path)
    where = f"experiment file {str(path)!r}"
    if not path.is_file():
        raise ExperimentFileError(f"{where} not found")
    spec = importlib.util.spec_from_file_location(f"nlvrl_experiment_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except SyntaxError as error:
        raise ExperimentFileError(f"{where}: syntax error at line {error.lineno}: {error.msg}") from error
    except Exception as error:  # whatever the file's own code raises
        line = _failing_line(error, path.resolve()) or _failing_line(error, path)
        at = f" at line {line}" if line else ""
        message = " ".join(str(error).split())   # one line, as the command line reports it
        raise ExperimentFileError(f"{where}: {type(error).__name__}{at}: {message}") from error
    presets = getattr(module, "PRESETS", None)
    if presets is None:
        raise ExperimentFileError(f"{where} defines no PRESETS (a dict of preset name to "
                                  "nlvrl.experiments.config.Experiment: 'quick', 'default', 'full')")
    if not isinstance(presets, dict):
        raise ExperimentFileError(f"{where}: PRESETS is of type {type(presets).__name__}; it must be a dict of "
                                  "preset name to nlvrl.experiments.config.Experiment")
    for name, value in presets.items():
        if not isinstance(value, Experiment):
            raise ExperimentFileError(f"{where}: PRESETS[{name!r}] is of type {type(value).__name__}, not "
                                      "nlvrl.experiments.config.Experiment")
    if preset not in presets:
        raise ExperimentFileError(f"{where}: PRESETS has no preset {preset!r}; it has: "
                                  f"{', '.join(map(str, presets)) or 'none'}")
    return presets[preset]
