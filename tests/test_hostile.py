"""Hostile inputs (issue 22): each is refused early and by name, or warned about once.

Every refusal is checked for its exception type, the parameter its message names,
the exit status where it comes through the command line, and that no heavy work
ran first: the photon pass and the camera pass are replaced by functions that
fail the test if called (:func:`no_heavy_work`), and the memory refusals are timed
(they must come before anything of their size is allocated).
"""
import math
import time

import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and plugins first)
import drjit as dr
import mitsuba as mi

from nlvrl import memory, scenes
from nlvrl.__main__ import main
from nlvrl.errors import is_bad_input, log_to_stderr, one_line, root_cause
from nlvrl.integrators import common, vpm, vrl
from nlvrl.integrators.photons import PhotonTargets
from nlvrl.media import marcher
from nlvrl.media.nonlinear import scene_medium

T = mi.ScalarTransform4f
FAST_S = 2.0   # a refusal before the work takes well under this
INTEGRATORS = ("nlvrl_volpath", "nlvrl_vpm", "nlvrl_vrl")
SMALL = {"nlvrl_volpath": {}, "nlvrl_vpm": {"volume_photons": 500}, "nlvrl_vrl": {"vrl_count": 50}}


class HeavyWork(AssertionError):
    """Raised by the stand-ins of the photon pass and the camera pass."""


@pytest.fixture
def no_heavy_work(monkeypatch):
    def refuse(*args, **kwargs):
        raise HeavyWork("heavy work ran before the refusal")
    for module in (vpm, vrl):
        monkeypatch.setattr(module, "trace_photons", refuse)
    monkeypatch.setattr(common, "camera_pass", refuse)


@pytest.fixture(autouse=True)
def no_process_limit():
    yield
    memory.set_limit(None)


def medium(**props):
    return {"type": "nlvrl_nonlinear", "sigma_t": 1.0, "albedo": 0.5, **props}


def scene_dict(boundary=None, medium_props=None, sensor=True, emitter=None, camera=(0, 0, -4),
               camera_medium=False, resolution=(4, 4), **shapes):
    """A medium in a unit cube (or ``boundary``: dict or dict of dicts) under a sky."""
    d = {"type": "scene", "fog": medium(**(medium_props or {}))}
    boundaries = boundary if boundary is not None and "type" not in boundary else {"box": boundary or {"type": "cube"}}
    for name, shape in boundaries.items():
        d[name] = {"bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}, **shape}
    if sensor:
        d["camera"] = {"type": "perspective", "to_world": T().look_at(origin=list(camera), target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": resolution[0], "height": resolution[1]},
                       "sampler": {"type": "independent", "sample_count": 1}}
        if camera_medium:
            d["camera"]["medium"] = {"type": "ref", "id": "fog"}
    d["light"] = emitter if emitter is not None else {"type": "constant"}
    if emitter == {}:
        del d["light"]
    d.update(shapes)
    return d


def refused(function, *args, **kwargs):
    """The root cause of what ``function`` raised (mi.render wraps a plugin's), and seconds taken."""
    start = time.perf_counter()
    with pytest.raises(Exception) as info:
        function(*args, **kwargs)
    return root_cause(info.value), time.perf_counter() - start


def render(scene, props, spp=1):
    return mi.render(scene, integrator=mi.load_dict(props), spp=spp)


def cli(argv, capsys):
    """``main(argv)``: (status, stderr)."""
    try:
        status = main(argv)
    except SystemExit as stop:
        status = stop.code
    return status, capsys.readouterr().err


def error_lines(stderr):
    return [line for line in stderr.splitlines() if "error:" in line]


@pytest.fixture
def xml(tmp_path):
    """Writes a scene file: a medium cube, a camera, a sky; ``medium``, ``sensor`` substituted."""
    def write(medium_xml='<float name="sigma_t" value="1"/>', sensor=True, name="scene.xml"):
        camera = ('<sensor type="perspective"><transform name="to_world"><lookat origin="0, 0, -4" '
                  'target="0, 0, 0" up="0, 1, 0"/></transform><film type="hdrfilm"><integer name="width" '
                  'value="4"/><integer name="height" value="4"/></film></sensor>') if sensor else ""
        path = tmp_path / name
        path.write_text(f'<scene version="3.0.0"><medium type="nlvrl_nonlinear" id="fog">{medium_xml}</medium>'
                        '<shape type="cube"><bsdf type="null"/><ref name="interior" id="fog"/></shape>'
                        f'{camera}<emitter type="constant"/></scene>')
        return str(path)
    return write


# ---------------------------------------------------------------- 1. memory budget
def test_ior_res_beyond_memory_is_refused_at_load_before_allocating():
    """ior_res=1e9 grew to 23.5 GB until the OOM killer; 1e12 cells would need 200 TB."""
    error, seconds = refused(mi.load_dict, medium(ior_bottom=1.0, ior_top=1.1, ior_res=1e12,
                                                  bbox_min=[0, 0, 0], bbox_max=[1, 1, 1]))
    assert "MemoryBudgetError" in str(error) and "ior_res" in one_line(error) and "GiB" in one_line(error)
    assert seconds < FAST_S


def test_ior_res_within_the_machine_but_beyond_a_set_limit_is_refused():
    memory.set_limit(2**30)
    error, seconds = refused(mi.load_dict, medium(ior_bottom=1.0, ior_top=1.1, ior_res=1e8,
                                                  bbox_min=[0, 0, 0], bbox_max=[1, 1, 1]))
    assert "nlvrl_nonlinear: ior_res" in one_line(error) and "1.0 GiB" in one_line(error)
    assert "layered index field (100000000 cells)" in one_line(error) and seconds < FAST_S


@pytest.mark.parametrize("name", INTEGRATORS)
def test_a_film_beyond_memory_is_refused_before_the_photon_and_camera_passes(name, no_heavy_work):
    """30000x30000 passed 4 GB in 6 s: the film and its per-sample buffers were not budgeted."""
    scene = mi.load_dict(scene_dict(resolution=(30000, 30000)))
    error, seconds = refused(render, scene, {"type": name, **SMALL[name]})
    assert isinstance(error, memory.MemoryBudgetError) and isinstance(error, ValueError)
    assert str(error).startswith(f"{name}: resolution/spp: the request would need about")
    assert "camera samples (30000×30000 × 1 spp)" in str(error) and seconds < FAST_S


def test_a_film_beyond_2_to_the_32_samples_is_refused_naming_resolution_and_spp(no_heavy_work):
    """100000x100000 failed after the photon pass with Dr.Jit's 'Tensor(): invalid size'."""
    scene = mi.load_dict(scene_dict(resolution=(100000, 100000)))
    error, _ = refused(render, scene, {"type": "nlvrl_vpm", "volume_photons": 500})
    assert type(error) is ValueError and str(error).startswith("resolution/spp:") and "2^32" in str(error)


def test_memory_limit_property_overrides_the_machine(no_heavy_work):
    scene = mi.load_dict(scene_dict(resolution=(64, 64)))
    error, _ = refused(render, scene, {"type": "nlvrl_volpath", "memory_limit": 1e5})
    assert isinstance(error, memory.MemoryBudgetError) and "memory_limit" in str(error)
    assert "resolution/spp" in str(error)


def test_photon_counts_beyond_memory_limit_are_refused_at_load_naming_the_count():
    error, _ = refused(mi.load_dict, {"type": "nlvrl_vpm", "volume_photons": 10**6, "memory_limit": 1e6})
    assert "nlvrl_vpm: volume_photons: the request would need about" in one_line(error)
    error, seconds = refused(mi.load_dict, {"type": "nlvrl_vrl", "vrl_count": 10**10})
    assert "nlvrl_vrl: vrl_count" in one_line(error) and "light trees" in one_line(error) and seconds < FAST_S


def test_photon_targets_fold_into_the_budget():
    targets = PhotonTargets(volume=1000, vrls=10, memory_limit=100.0)
    assert targets.estimated_bytes() == sum(item[2] for item in targets.memory_items()) == 2 * 4 * (1000 * 11 + 10 * 12)
    with pytest.raises(memory.MemoryBudgetError, match=r"^volume_photons: .*more than 0.0 MiB, memory_limit"):
        targets.check_memory()


def test_memory_limit_of_a_plugin_must_be_positive():
    for value in (0, -1.0, "8G", math.inf):
        error, _ = refused(mi.load_dict, {"type": "nlvrl_volpath", "memory_limit": value})
        assert "memory_limit: must be a finite number > 0" in one_line(error)


def test_cli_film_beyond_memory_exits_2_in_one_line(xml, tmp_path, capsys, no_heavy_work):
    status, err = cli(["render", xml(), "--integrator", "nlvrl_volpath", "--resolution", "30000x30000",
                       "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and len(error_lines(err)) == 1 and "resolution/spp" in err and "Traceback" not in err
    status, err = cli(["render", xml(), "--integrator", "nlvrl_volpath", "--resolution", "64x64",
                       "--memory-limit", "1M", "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and "more than 1.0 MiB, the process's limit (--memory-limit)" in err
    assert not list(tmp_path.glob("o.*"))


# ---------------------------------------------------------------- 2. unknown keys
def test_cli_unknown_integrator_key_is_named_with_exit_2(xml, tmp_path, capsys):
    status, err = cli(["render", xml(), "--integrator", "nlvrl_vrl", "--param", "vrl_cont=100",
                       "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and error_lines(err) == [
        "python -m nlvrl render: error: nlvrl_vrl: unknown parameter 'vrl_cont' (Mitsuba: unreferenced property; "
        "see the plugin's parameter table)"]


def test_cli_unknown_medium_key_is_named_with_exit_2(xml, tmp_path, capsys):
    status, err = cli(["render", xml('<float name="sigmat" value="1"/>'), "--integrator", "nlvrl_volpath",
                       "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and len(error_lines(err)) == 1 and "nlvrl_nonlinear: unknown parameter 'sigmat'" in err


def test_several_unknown_keys_are_all_named():
    with pytest.raises(RuntimeError) as info:
        mi.load_dict({"type": "nlvrl_vpm", "volume_photon": 10, "radius": 0.1})
    assert one_line(info.value).startswith("nlvrl_vpm: unknown parameters 'volume_photon', 'radius'")
    assert is_bad_input(info.value)


# ---------------------------------------------------------------- 3. sensors and emitters
def test_cli_scene_without_a_sensor_exits_2(xml, tmp_path, capsys):
    status, err = cli(["render", xml(sensor=False), "--integrator", "nlvrl_volpath", "--out", str(tmp_path / "o")],
                      capsys)
    assert status == 2 and "has no sensor" in err and "IndexError" not in err and len(error_lines(err)) == 1
    status, err = cli(["render", xml(sensor=False), "--integrator", "nlvrl_volpath", "--resolution", "4x4",
                       "--out", str(tmp_path / "o")], capsys)
    assert status == 2 and "no film (no sensor)" in err


@pytest.mark.parametrize("name", ("nlvrl_vpm", "nlvrl_vrl"))
def test_a_photon_pass_without_emitters_is_refused_naming_them(name, no_heavy_work):
    error, _ = refused(render, mi.load_dict(scene_dict(emitter={})), {"type": name, **SMALL[name]})
    assert type(error) is ValueError and str(error) == f"scene: has no emitter, and the photon pass of {name} needs at least one"


def test_volpath_without_emitters_warns(capfd, no_heavy_work):
    log_to_stderr()
    refused(render, mi.load_dict(scene_dict(emitter={})), {"type": "nlvrl_volpath"})
    assert "nlvrl_volpath: the scene has no emitter: the image is black" in capfd.readouterr().err


@pytest.mark.parametrize("name", INTEGRATORS)
@pytest.mark.parametrize("emitter, key", [
    ({"type": "point", "position": [math.nan, 0, 0]}, "position"),
    ({"type": "point", "position": [0, math.inf, 0]}, "position"),
    ({"type": "constant", "radiance": {"type": "rgb", "value": [math.nan, 1, 1]}}, "radiance.value"),
])
def test_non_finite_emitters_are_refused_by_name(name, emitter, key, no_heavy_work):
    error, _ = refused(render, mi.load_dict(scene_dict(emitter=emitter)), {"type": name, **SMALL[name]})
    assert type(error) is ValueError and str(error).startswith(f"{name}: emitter 'light': {key} must be finite")


# ---------------------------------------------------------------- 4, 5. boundaries
def test_a_flat_rectangle_boundary_says_flat_not_bbox(no_heavy_work):
    """It got an error about a bbox the user never gave."""
    scene = mi.load_dict(scene_dict({"type": "rectangle"}, {"ior_bottom": 1.0, "ior_top": 1.1, "ior_res": 8}))
    error, _ = refused(render, scene, {"type": "nlvrl_vpm", "volume_photons": 500})
    assert type(error) is ValueError and "boundary (shape 'box') is flat" in str(error) and "bbox_min" not in str(error)


OPEN_BOUNDARIES = {
    "cylinder": ({"type": "cylinder"}, "shape 'box' (a cylinder is open at its ends)"),
    "disk": ({"type": "disk", "to_world": T().rotate([1, 0, 0], 30)}, "shape 'box' (a disk that caps no cylinder)"),
    "cylinder with one cap": ({"c": {"type": "cylinder"}, "cap": {"type": "disk"}}, "shape 'c' (a cylinder"),
    "cube and a rectangle": ({"b": {"type": "cube"}, "r": {"type": "rectangle", "to_world": T().translate([0, 0, 3])}},
                             "a mesh merged from the shapes sharing its BSDF and media (4 of its edges"),
}


@pytest.mark.parametrize("case", sorted(OPEN_BOUNDARIES))
def test_open_boundaries_are_refused_naming_the_shape(case, no_heavy_work):
    """An open cylinder was accepted, and the three integrators disagreed (0.334 / 0.385 / 0.363)."""
    boundary, named = OPEN_BOUNDARIES[case]
    scene = mi.load_dict(scene_dict(boundary))
    error, _ = refused(scene_medium, scene)
    assert type(error) is ValueError and "the medium's boundary is open at " + named in str(error)


@pytest.mark.parametrize("name", INTEGRATORS)
def test_every_integrator_refuses_an_open_cylinder_before_its_work(name, no_heavy_work):
    error, _ = refused(render, mi.load_dict(scene_dict({"type": "cylinder"})), {"type": name, **SMALL[name]})
    assert type(error) is ValueError and "open at shape 'box'" in str(error)


def open_box_mesh(fog):
    """A unit cube without its top face (4 boundary edges), a Mitsuba mesh whose interior is ``fog``."""
    cube = mi.load_dict({"type": "cube"})
    vertices = np.array(cube.vertex_positions_buffer()).reshape(-1, 3)
    faces = np.array(cube.faces_buffer()).reshape(-1, 3)
    keep = faces[~np.all(vertices[faces][:, :, 1] > 0.99, axis=1)]
    props = mi.Properties()
    props["interior"], props["bsdf"] = fog, mi.load_dict({"type": "null"})
    mesh = mi.Mesh("open-box", len(vertices), len(keep), props)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(vertices.ravel().astype(np.float32))
    params["faces"] = mi.UInt32(keep.ravel().astype(np.uint32))
    params.update()
    return mesh


def test_a_mesh_with_boundary_edges_is_refused_saying_where(no_heavy_work):
    fog = mi.load_dict(medium())
    scene = mi.load_dict(scene_dict({}, fog=fog, box=open_box_mesh(fog)))
    error, _ = refused(render, scene, {"type": "nlvrl_vpm", "volume_photons": 500})
    assert type(error) is ValueError and ("open at shape 'box' (4 of its edges belong to one face only, one at "
                                          "[0.0, 1.0, -1.0])") in str(error)


@pytest.mark.parametrize("boundary", [
    {"type": "sphere"},
    {"c": {"type": "cylinder", "p0": [0, 0, 0], "p1": [0, 0, 2], "radius": 0.5},
     "d0": {"type": "disk", "to_world": T().scale(0.5)},
     "d1": {"type": "disk", "to_world": T().translate([0, 0, 2]).rotate([1, 0, 0], 180).scale(0.5)}},
    {f"side{i}": {"type": "rectangle", "to_world": T().rotate(axis, angle).translate([0, 0, 1])}
     for i, (axis, angle) in enumerate([([1, 0, 0], 0), ([1, 0, 0], 90), ([1, 0, 0], 180), ([1, 0, 0], 270),
                                        ([0, 1, 0], 90), ([0, 1, 0], -90)])},
    {"a": {"type": "cube"}, "b": {"type": "cube", "to_world": T().translate([3, 0, 0])}},
], ids=["sphere", "capped cylinder", "six rectangles", "two cubes"])
def test_closed_boundaries_are_accepted(boundary):
    assert scene_medium(mi.load_dict(scene_dict(boundary))) is not None


def test_walls_with_the_medium_on_both_sides_are_not_its_boundary():
    """The laser tank's mirrors are rectangles inside the medium."""
    assert scene_medium(mi.load_dict(scenes.laser(resolution=(4, 4)))) is not None


# ---------------------------------------------------------------- 6. camera inside
def test_a_camera_inside_the_medium_without_its_reference_warns_once(capfd, no_heavy_work):
    """It rendered about 20x too dark, silently."""
    log_to_stderr()
    integrator = mi.load_dict({"type": "nlvrl_volpath"})
    scene = mi.load_dict(scene_dict(camera=(0, 0.2, -0.5)))
    for _ in range(2):
        refused(mi.render, scene, integrator=integrator)
    err = capfd.readouterr().err
    assert err.count("the camera 'camera' is inside the medium 'fog', but its sensor has no medium reference") == 1
    for kwargs in ({"camera": (0, 0.2, -0.5), "camera_medium": True}, {"camera": (0, 0.2, -4)}):
        refused(mi.render, mi.load_dict(scene_dict(**kwargs)), integrator=mi.load_dict({"type": "nlvrl_volpath"}))
        assert "is inside the medium" not in capfd.readouterr().err


# ---------------------------------------------------------------- 7. paths never cut silently
def test_paths_cut_at_max_pieces_are_counted_and_warned_once(capfd):
    log_to_stderr()
    scene = mi.load_dict(scene_dict(medium_props={"ior_bottom": 1.0, "ior_top": 1.3, "ior_res": 64, "sigma_t": 0.1}))
    cut = mi.load_dict({"type": "nlvrl_volpath", "max_pieces": 3})
    for _ in range(2):
        mi.render(scene, integrator=cut, spp=4)
        assert cut.record["paths_cut"] > 0
    err = capfd.readouterr().err
    assert err.count("paths were cut at the marcher's limit of 3 straight pieces") == 1 and "raise max_pieces" in err
    whole = mi.load_dict({"type": "nlvrl_volpath"})
    mi.render(scene, integrator=whole, spp=4)
    assert whole.record["paths_cut"] == 0 and "cut" not in capfd.readouterr().err


def test_the_marcher_counts_exactly_the_lanes_it_cuts():
    """Rays across 64 layers, cut at 10 pieces; rays that escape before are not counted."""
    scene = mi.load_dict(scene_dict(medium_props={"ior_bottom": 1.0, "ior_top": 1.3, "ior_res": 64,
                                                  "bbox_min": [-1, -1, -1], "bbox_max": [1, 1, 1]}))
    fog = scene_medium(scene)
    up = mi.Vector3f(0, 1, 0) + dr.zeros(mi.Vector3f, 3)
    origin = mi.Point3f([0, 0, 0.0], [-0.9, 0.9, -0.9], [0, 0, 0])   # the second starts in the top layer

    def on_event(event, state, sampler):
        return state, event.direction, mi.Bool(True)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, 3)
    with marcher.PathsCut() as cut:
        _, state = marcher.march(scene, fog, origin, up, mi.Bool(True), sampler, on_event, mi.UInt32(0),
                                 sample_scattering=False, max_pieces=10)
        assert cut.count() == 2
    assert np.array(state.cut).tolist() == [True, False, True]


def test_an_ior_step_too_small_for_the_box_is_refused_at_load():
    """ior_step=1e-7 rendered black (volpath) or ran past 150 s (nlvrl_vrl)."""
    error, _ = refused(mi.load_dict, medium(ior_gradient_n2=[0, 0.1, 0], ior_step=1e-7,
                                            bbox_min=[0, 0, 0], bbox_max=[1, 1, 1]))
    assert "nlvrl_nonlinear: ior_step: must be >= 0.00173205 for this box" in one_line(error)
    assert "100 crossings within the marcher's 100000 pieces" in one_line(error)


def test_an_ior_step_too_small_for_the_boundary_shape_is_refused_at_the_first_render(no_heavy_work):
    """Without bbox_min/bbox_max the box is the boundary's, known only then."""
    scene = mi.load_dict(scene_dict({"type": "cube", "to_world": T().scale(100)},
                                    {"ior_gradient_n2": [0, 0.001, 0], "ior_step": 0.01}))
    error, _ = refused(render, scene, {"type": "nlvrl_volpath"})
    assert type(error) is ValueError and "ior_step: must be >= 0.34641" in str(error)


# ---------------------------------------------------------------- 8. VRLs' single scattering by photons
def test_vrl_single_scattering_by_photons_without_photons_is_refused_at_load():
    error, seconds = refused(mi.load_dict, {"type": "nlvrl_vrl", "components": "single",
                                            "single_scattering": "photons", "volume_photons": 0})
    assert one_line(error).startswith("ValueError: nlvrl_vrl: volume_photons: components='single' with "
                                      "single_scattering='photons' needs volume photons") and seconds < FAST_S


# ---------------------------------------------------------------- 9. command-line errors
@pytest.mark.parametrize("argv_tail, named", [
    (["--param", "chord_tolerance=abc"], "chord_tolerance"),
    (["--param", "vrl_count=-3"], "vrl_count"),
    (["--param", "vrl_count=1e12"], "vrl_count"),
    (["--param", "lightcut=fastest"], "lightcut"),
    (["--param", "visibility=maybe"], "visibility"),
    (["--spp", "many"], "--spp"),
    (["--resolution", "64x"], "--resolution"),
    (["--resolution", "-4x4"], "--resolution"),
    (["--memory-limit", "0"], "--memory-limit"),
    (["--memory-limit", "lots"], "--memory-limit"),
    (["--param", "memory_limit=-1"], "memory_limit"),
])
def test_cli_bad_input_is_one_line_with_exit_2(xml, tmp_path, capsys, argv_tail, named):
    status, err = cli(["render", xml(), "--integrator", "nlvrl_vrl", "--out", str(tmp_path / "o"), *argv_tail], capsys)
    assert status == 2 and len(error_lines(err)) == 1 and named in error_lines(err)[0], err
    assert "Traceback" not in err and "usage:" not in err


def test_cli_traceback_only_with_debug(xml, tmp_path, capsys):
    argv = ["render", xml(), "--integrator", "nlvrl_vrl", "--param", "seed=99999999999", "--out", str(tmp_path / "o")]
    status, err = cli(argv, capsys)
    assert status == 2 and "Traceback" not in err and "seed: must be an integer in [0, 2^32)" in err
    status, err = cli(argv + ["--debug"], capsys)
    assert status == 2 and "Traceback" in err and error_lines(err)[-1].startswith("python -m nlvrl render: error:")


def test_cli_any_other_failure_is_one_line_with_exit_1(xml, tmp_path, capsys, monkeypatch):
    import nlvrl.__main__ as cli_module

    def broken(*args, **kwargs):
        raise KeyError("film")
    monkeypatch.setattr(cli_module, "load_scene", broken)
    status, err = cli(["render", xml(), "--integrator", "path", "--out", str(tmp_path / "o")], capsys)
    assert status == 1 and error_lines(err) == ["python -m nlvrl render: error: 'film'"] and "Traceback" not in err


# ---------------------------------------------------------------- more hostile parameters
BAD_INTEGRATOR_PROPS = [
    ("nlvrl_volpath", {"max_depth": math.nan}, "max_depth"),
    ("nlvrl_volpath", {"rr_depth": "five"}, "rr_depth"),
    ("nlvrl_volpath", {"max_pieces": -10}, "max_pieces"),
    ("nlvrl_vpm", {"volume_photons": -1}, "volume_photons"),
    ("nlvrl_vpm", {"volume_photons": 2.5}, "volume_photons"),
    ("nlvrl_vpm", {"global_photons": "many"}, "global_photons"),
    ("nlvrl_vpm", {"volume_radius": 0.0}, "volume_radius"),
    ("nlvrl_vpm", {"surface_radius": -0.1}, "surface_radius"),
    ("nlvrl_vpm", {"volume_radius": math.inf}, "volume_radius"),
    ("nlvrl_vpm", {"radius_units": "metres"}, "radius_units"),
    ("nlvrl_vpm", {"components": "everything"}, "components"),
    ("nlvrl_vpm", {"camera_rays": "bent"}, "camera_rays"),
    ("nlvrl_vpm", {"max_depth": 0}, "max_depth"),
    ("nlvrl_vpm", {"seed": 2**33}, "seed"),
    ("nlvrl_vpm", {"seed": -1}, "seed"),
    ("nlvrl_vpm", {"chord_tolerance": 0.0}, "chord_tolerance"),
    ("nlvrl_vpm", {"components": "volume", "volume_photons": 0}, "volume_photons"),
    ("nlvrl_vpm", {"components": "surface", "global_photons": 0, "caustic_photons": 0},
     "global_photons/caustic_photons"),
    ("nlvrl_vrl", {"vrl_count": "lots"}, "vrl_count"),
    ("nlvrl_vrl", {"vrl_count": 0}, "vrl_count"),
    ("nlvrl_vrl", {"vrl_tolerance": 5.0}, "vrl_tolerance"),
    ("nlvrl_vrl", {"sampling": "fast"}, "sampling"),
    ("nlvrl_vrl", {"query": "both"}, "query"),
    ("nlvrl_vrl", {"lightcut": True}, "lightcut"),
    ("nlvrl_vrl", {"tree_method": "octree"}, "tree_method"),
    ("nlvrl_vrl", {"error_threshold": -0.5}, "error_threshold"),
    ("nlvrl_vrl", {"max_cut": 0}, "max_cut"),
    ("nlvrl_vrl", {"max_leaves": -1}, "max_leaves"),
    ("nlvrl_vrl", {"tree_piece_fraction": -0.1}, "tree_piece_fraction"),
    ("nlvrl_vrl", {"tree_piece_fraction": 2.0}, "tree_piece_fraction"),
    ("nlvrl_vrl", {"tree_piece_fraction": "fine"}, "tree_piece_fraction"),
    ("nlvrl_vrl", {"beam_piece_fraction": -0.1}, "beam_piece_fraction"),
    ("nlvrl_vrl", {"beam_piece_fraction": float("nan")}, "beam_piece_fraction"),
    ("nlvrl_vrl", {"min_distance_clamp": -1.0}, "min_distance_clamp"),
    ("nlvrl_vrl", {"indirect_beam_count": -2}, "indirect_beam_count"),
    ("nlvrl_vrl", {"indirect_beam_radius": 0.0}, "indirect_beam_radius"),
    ("nlvrl_vrl", {"single_scattering": "rays"}, "single_scattering"),
    ("nlvrl_vrl", {"visibility": 0}, "visibility"),
    ("nlvrl_vrl", {"memory_limit": math.nan}, "memory_limit"),
]


@pytest.mark.parametrize("name, props, named", BAD_INTEGRATOR_PROPS,
                         ids=[f"{n}-{'-'.join(p)}" for n, p, _ in BAD_INTEGRATOR_PROPS])
def test_bad_integrator_parameters_are_refused_at_load_naming_them(name, props, named):
    error, seconds = refused(mi.load_dict, {"type": name, **props})
    assert is_bad_input(error) and f"{named}:" in one_line(error) and seconds < FAST_S, one_line(error)
    assert f"{name}: " in one_line(error), one_line(error)   # the plugin is named too


BOX = {"bbox_min": [-1, -1, -1], "bbox_max": [1, 1, 1]}
BAD_MEDIUM_PROPS = [
    ({"ior_step": "fine", "ior_gradient_n2": [0, 0.1, 0], **BOX}, "ior_step"),
    ({"ior_step": math.inf, "ior_gradient_n2": [0, 0.1, 0], **BOX}, "ior_step"),
    ({"ior_n0": -1.0, "ior_gradient_n2": [0, 0.1, 0], **BOX}, "ior_n0"),
    ({"ior_res": 8, "ior_bottom": "high", "ior_top": 1.0, **BOX}, "ior_bottom"),
    ({"ior_res": 8, "ior_bottom": 1.0, "ior_top": math.inf, **BOX}, "ior_top"),
    ({"ior_res": 8, "ior_bottom": 1.0, "ior_top": 1.1, "bbox_min": [math.nan, 0, 0], "bbox_max": [1, 1, 1]}, "bbox"),
    ({"ior_res": 8, "ior_bottom": 1.0, "ior_top": 1.1, "bbox_min": [1, 1, 1], "bbox_max": [0, 0, 0]}, "bbox"),
    ({"ior_values": mi.TensorXf(np.zeros(0, np.float32)), **BOX}, "ior_values"),
    ({"ior_grid": mi.TensorXf(np.full((2, 2, 2), np.inf, np.float32)), **BOX}, "ior_grid"),
    ({"ior_type": "grid", **BOX}, "ior_grid"),
    ({"ior_type": "constant", "ior_res": 4}, "ior_res"),
    ({"radiance": "fancy"}, "radiance"),
    ({"scale": math.inf}, "scale"),
    ({"sigma_t": True}, "sigma_t"),
    ({"albedo": "white"}, "albedo"),
]


@pytest.mark.parametrize("props, named", BAD_MEDIUM_PROPS, ids=[f"{n}{i}" for i, (_, n) in enumerate(BAD_MEDIUM_PROPS)])
def test_bad_medium_parameters_are_refused_at_load_naming_them(props, named):
    error, seconds = refused(mi.load_dict, medium(**props))
    assert is_bad_input(error) and named in one_line(error) and seconds < FAST_S, one_line(error)
    assert "nlvrl_nonlinear: " in one_line(error), one_line(error)


@pytest.mark.parametrize("kwargs, named", [({"resolution": (0, 4)}, "resolution"), ({"resolution": "big"}, "resolution"),
                                           ({"spp": 0}, "spp")])
def test_scene_builders_refuse_bad_sizes(kwargs, named):
    with pytest.raises(ValueError, match=f"^{named}:"):
        scenes.cornell(**kwargs)


def test_a_memory_size_on_the_command_line_reads_binary_units():
    from nlvrl.__main__ import memory_size
    assert [memory_size(t) for t in ("512", "1K", "16G", "1.5GiB", "2mb")] == [512, 1024, 16 * 2**30, 1.5 * 2**30,
                                                                               2 * 2**20]
