"""Command line: ``python -m nlvrl render SCENE --integrator NAME --out STEM``.

Renders one scene with one integrator, writes ``STEM.exr`` (float32, with the
settings and timings as metadata) and ``STEM.png`` (sRGB preview), and prints
one JSON record of the run. The console script ``nlvrl`` is :func:`main`.
Exit status: 0 on success, 2 for bad input (unknown scene or integrator,
unwritable output, malformed option, a parameter a plugin refuses or does not
take, a scene without a sensor, a request beyond the memory budget of
:mod:`nlvrl.memory`), 1 when loading or rendering fails otherwise. Every error
is one line on stderr; ``--debug`` prints the traceback before it.
"""
import argparse
import importlib
import json
import math
import os
import pathlib
import sys
import time

import nlvrl  # variant and LLVM set-up, plugin registration
import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import io, memory
from nlvrl.errors import log_to_stderr, report
from nlvrl.integrators.common import camera_pass_items
from nlvrl._plugins import PLUGIN_MODULES

# Shown when an integrator name is unknown; Mitsuba cannot list its plugins.
BUILTIN_INTEGRATOR_EXAMPLES = ("path", "volpath", "volpathmis", "direct", "prb", "prbvolpath")
PHOTON_PASS_INTEGRATORS = ("nlvrl_vpm", "nlvrl_vrl")  # integrators whose 'seed' seeds a photon pass


class UsageError(ValueError):
    """A command-line value that names nothing usable (exit status 2)."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with its errors in one line (no usage block), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def parse_value(text):
    """A ``--param`` value as bool (true/false), int, float, or else the string."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for convert in (int, float):
        try:
            return convert(text)
        except ValueError:
            pass
    return text


def parse_param(text):
    """``key=value`` → ``(key, parsed value)`` (argparse type)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected key=value, got {text!r}")
    if key == "type":
        raise argparse.ArgumentTypeError("'type' is set by --integrator")
    value = parse_value(value.strip())
    if isinstance(value, float) and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{key}: the value must be finite, got {value}")
    return key, value


def parse_resolution(text):
    """``WxH`` → ``(W, H)`` positive integers (argparse type)."""
    width, sep, height = text.lower().partition("x")
    try:
        size = (int(width), int(height))
    except ValueError:
        size = None
    if not sep or size is None or min(size) < 1:
        raise argparse.ArgumentTypeError(f"expected WxH with positive integers (e.g. 256x256), got {text!r}")
    return size


def positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


SIZE_UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}


def memory_size(text):
    """A ``--memory-limit`` value: bytes, or a number with K, M, G or T (binary units, an
    optional trailing B or iB), e.g. 16G, 512MiB."""
    number = text.strip().lower().removesuffix("ib").removesuffix("b")
    unit = number[-1:] if number[-1:] in SIZE_UNITS else ""
    try:
        value = float(number[:len(number) - len(unit)]) * SIZE_UNITS[unit]
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a size > 0 such as 16G or 512M, got {text!r}")
    return value


MAX_SEED = 2 ** 32 - 1   # seeds reach the samplers as 32-bit integers


def seed_argument(text):
    """A ``--seed`` value: an integer in [0, 2^32 - 1]."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, {MAX_SEED}], got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, {MAX_SEED}], got {value}")
    return value


def known_scenes():
    """nlvrl's named scene builders (``nlvrl.scenes.SCENES``), or {} if none."""
    try:
        scenes = importlib.import_module("nlvrl.scenes")
    except ImportError:
        return {}
    return dict(getattr(scenes, "SCENES", {}))


def nlvrl_integrators():
    """Names of the integrators that nlvrl's plugin modules register."""
    names = []
    for module_name in PLUGIN_MODULES:
        module = importlib.import_module(module_name)
        if getattr(module, "PLUGIN_KIND", None) == "integrator":
            names.append(module.PLUGIN_NAME)
    return names


def resolve_scene(text):
    """SCENE → ``(xml_path, None)`` or ``(None, builder)``; UsageError if neither."""
    path = pathlib.Path(text)
    if path.suffix.lower() == ".xml" or path.is_file():
        if not path.is_file():
            raise UsageError(f"scene file {text!r} not found")
        return path, None
    scenes = known_scenes()
    if text not in scenes:
        known = ", ".join(sorted(scenes)) or "none available yet"
        raise UsageError(f"unknown scene {text!r}; known scenes: {known}; or give the path of a "
                         "Mitsuba XML file")
    return None, scenes[text]


def load_scene(xml_path, builder, resolution=None):
    """Instantiate a scene from an XML file or a builder's dict, with every
    film's size set to ``resolution`` ((W, H) or None to keep it).

    The size is changed in Mitsuba's parsed scene before instantiation, not
    after: a camera converts its field of view to the x axis when it is
    built (``fov_axis``), so resizing a built camera would change its view.
    """
    config = mi.parser.ParserConfig(mi.variant())
    if xml_path is not None:
        state = mi.parser.parse_file(config, str(xml_path))
    else:
        state = mi.parser.parse_dict(config, builder())
    if resolution is not None:
        films = [node for node in state.nodes if node.type == mi.ObjectType.Film]
        if not films:
            raise UsageError("the scene has no film (no sensor) whose resolution --resolution could set")
        for film in films:
            film.props["width"], film.props["height"] = resolution
    mi.parser.transform_all(config, state)
    if xml_path is None:
        return mi.parser.instantiate(config, state)
    # Relative file names in the XML (meshes, textures) are relative to its
    # folder, as mi.load_file resolves them.
    previous = mi.file_resolver()
    resolver = mi.FileResolver(previous)
    resolver.prepend(str(xml_path.resolve().parent))
    mi.set_file_resolver(resolver)
    try:
        return mi.parser.instantiate(config, state)
    finally:
        mi.set_file_resolver(previous)


def create_integrator(name, params):
    """The integrator plugin ``name`` with properties ``params``.

    Raises UsageError when Mitsuba knows no plugin ``name`` or it is not an
    integrator, RuntimeError (Mitsuba's message) for bad properties.
    """
    try:
        integrator = mi.load_dict({"type": name, **params})
    except RuntimeError as error:
        if f'Plugin "{name}" not found' in str(error):
            raise UsageError(
                f"unknown integrator {name!r}: Mitsuba has no plugin of that name (built-in ones "
                f"include {', '.join(BUILTIN_INTEGRATOR_EXAMPLES)}; nlvrl's: "
                f"{', '.join(nlvrl_integrators()) or 'none registered'})") from None
        raise RuntimeError(f"cannot create integrator {name!r} with parameters {params}: {error}") from None
    if not isinstance(integrator, mi.Integrator):
        raise UsageError(f"{name!r} is a Mitsuba {type(integrator).__name__} plugin, not an integrator")
    return integrator


def render(args, argv):
    """Run the ``render`` command; returns the record printed."""
    start = time.perf_counter()
    stem = os.fspath(args.out)
    for suffix in (".exr", ".png"):
        # Checked first so a long render never ends in an unwritable folder.
        try:
            io.prepare_output_path(stem + suffix)
        except OSError as error:
            raise UsageError(f"cannot write --out {stem!r}: {error}") from None
    xml_path, builder = resolve_scene(args.scene)
    params = dict(args.param)
    if args.integrator in PHOTON_PASS_INTEGRATORS:
        params.setdefault("seed", args.seed)   # --seed seeds the photon pass too

    memory.set_limit(args.memory_limit)
    integrator = create_integrator(args.integrator, params)
    scene = load_scene(xml_path, builder, args.resolution)
    if not scene.sensors():
        raise UsageError(f"scene {args.scene!r} has no sensor; add one (e.g. <sensor type=\"perspective\">)")
    sensor = scene.sensors()[0]
    spp = args.spp or sensor.sampler().sample_count()
    # Mitsuba's own integrators have the same per-sample buffers; nlvrl's check the rest.
    memory.check(camera_pass_items(sensor, spp))
    load_s = time.perf_counter() - start

    render_start = time.perf_counter()
    image = mi.render(scene, integrator=integrator, spp=spp, seed=args.seed)
    dr.eval(image)
    dr.sync_thread()
    render_s = time.perf_counter() - render_start

    record = {
        "scene": args.scene, "integrator": args.integrator, "params": params, "spp": int(spp),
        "seed": args.seed, "resolution": [int(v) for v in sensor.film().size()],
        "variant": mi.variant(), "mitsuba": mi.__version__, "nlvrl": nlvrl.__version__,
        "argv": list(argv), "load_s": load_s, "render_s": render_s,
        "image_mean": [float(m) for m in io.as_image(image).mean(axis=(0, 1), dtype=np.float64)],
    }
    exr_path, png_path = io.save_render(stem, image, record)
    return {**record, "total_s": time.perf_counter() - start, "exr": str(exr_path), "png": str(png_path)}


def build_parser():
    """The argument parser of ``python -m nlvrl``; returns (parser, render parser)."""
    parser = ArgumentParser(prog="python -m nlvrl", description="nlvrl command line.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    render_parser = commands.add_parser(
        "render", help="render one scene with one integrator",
        description="Render one scene with one integrator; write STEM.exr (float32 data, with the "
                    "settings and timings as metadata) and STEM.png (sRGB preview), and print one "
                    "JSON record: the settings, load_s (scene and integrator set-up), render_s, "
                    "total_s (including writing) in seconds, image_mean per channel, and the paths.",
        epilog="example: python -m nlvrl render scene.xml --integrator path --spp 64 "
               "--resolution 256x256 --param max_depth=8 --out results/scene_path")
    render_parser.add_argument(
        "scene", metavar="SCENE",
        help="a scene name from nlvrl.scenes.SCENES, or the path of a Mitsuba XML scene file")
    render_parser.add_argument(
        "--integrator", required=True, metavar="NAME",
        help="any Mitsuba integrator plugin name: built-in (path, volpath, ...) or nlvrl's "
             "(nlvrl_volpath, nlvrl_vpm, nlvrl_vrl, ...); replaces the scene's integrator")
    render_parser.add_argument(
        "--spp", type=positive_int, metavar="N",
        help="samples per pixel (default: the scene sampler's sample_count)")
    render_parser.add_argument(
        "--seed", type=seed_argument, default=0, metavar="S",
        help="seed of the render (default 0): the camera sampler, and for nlvrl_vpm and nlvrl_vrl "
             "also the photon pass unless --param seed=... sets it apart; equal seeds give equal "
             "images")
    render_parser.add_argument(
        "--resolution", type=parse_resolution, metavar="WxH",
        help="film width x height in pixels, e.g. 256x256 (default: the scene's); the field of "
             "view keeps the scene's meaning (fov_axis)")
    render_parser.add_argument(
        "--param", type=parse_param, nargs="+", action="extend", default=[], metavar="KEY=VALUE",
        help="integrator property, repeatable (--param max_depth=8 hide_emitters=true); values "
             "are parsed as bool (true/false), int, float, else string")
    render_parser.add_argument(
        "--out", required=True, metavar="STEM",
        help="output path without extension: writes STEM.exr and STEM.png (folders are created)")
    render_parser.add_argument(
        "--memory-limit", type=memory_size, metavar="SIZE",
        help="memory the render may take, e.g. 16G (default: what the machine has available); a "
             "request estimated beyond it is refused before anything is allocated (nlvrl.memory)")
    render_parser.add_argument(
        "--debug", action="store_true",
        help="on an error, print the whole traceback (by default only its root cause, in one "
             "line; exit status 2 for bad input, 1 for other failures)")
    return parser, render_parser


def main(argv=None):
    """Entry point of ``python -m nlvrl`` and the ``nlvrl`` console script.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns the exit status: 0, 2 for bad input (argparse exits by itself with 2 on usage
    errors), 1 for other failures; errors are reported by their root cause in one line.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, render_parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    log_to_stderr()
    try:
        record = render(args, argv)
    except Exception as error:   # one line for every failure (the traceback with --debug)
        return report(render_parser.prog, error, args.debug)
    print(json.dumps(record), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
