"""``python -m nlvrl render``: help, one real render end to end, and the
errors a user meets (unknown scene or integrator, unwritable output)."""
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant set-up before mitsuba)
from nlvrl import io
from nlvrl.__main__ import main, parse_value

ROOT = pathlib.Path(__file__).resolve().parents[1]
OPTIONS = ("SCENE", "--integrator", "--spp", "--seed", "--resolution", "--param", "--out")

# A diffuse sphere under a uniform sky: small, quick, no external files.
SCENE_XML = """<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, -4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="2"/></sampler>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
    </sensor>
    <shape type="sphere"><bsdf type="diffuse"/></shape>
    <emitter type="constant"><rgb name="radiance" value="1.0"/></emitter>
</scene>
"""


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "sphere.xml"
    path.write_text(SCENE_XML)
    return path


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "nlvrl", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


def test_help_explains_every_option():
    result = run_cli("render", "--help")
    assert result.returncode == 0, result.stderr
    for option in OPTIONS:
        assert option in result.stdout, option
    assert "JSON" in result.stdout


def test_render_writes_exr_png_and_prints_a_json_record(scene_file, tmp_path):
    stem = tmp_path / "out" / "sphere_path"
    result = run_cli("render", str(scene_file), "--integrator", "path", "--spp", "4", "--seed", "3",
                     "--resolution", "16x12", "--param", "max_depth=3", "hide_emitters=false",
                     "--out", str(stem))
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout.strip().splitlines()[-1])
    for key in ("load_s", "render_s", "total_s"):
        assert record[key] >= 0
    assert record["total_s"] >= record["load_s"] + record["render_s"]
    assert record["params"] == {"max_depth": 3, "hide_emitters": False}
    assert (record["spp"], record["seed"], record["resolution"]) == (4, 3, [16, 12])

    image, metadata = io.read_exr(stem.with_suffix(".exr"))
    assert image.shape == (12, 16, 3)
    assert record["image_mean"] == pytest.approx(image.mean(axis=(0, 1)).tolist(), rel=1e-6)
    # Sky radiance 1 everywhere and a diffuse sphere of albedo 0.5 below it.
    assert 0.3 < np.mean(image) < 1.0 + 1e-5
    assert metadata["integrator"] == "path" and metadata["params"] == record["params"]
    assert metadata["render_s"] == record["render_s"]
    assert stem.with_suffix(".png").stat().st_size > 0


def test_scene_resolution_and_spp_defaults_come_from_the_scene(scene_file, tmp_path, capsys):
    assert main(["render", str(scene_file), "--integrator", "path", "--out", str(tmp_path / "a")]) == 0
    record = json.loads(capsys.readouterr().out)
    assert (record["spp"], record["resolution"]) == (2, [8, 8])


def run_main_failing(argv, capsys):
    """main(argv) must stop with a non-zero status; returns (status, stderr)."""
    try:
        status = main(argv)
    except SystemExit as stop:
        status = stop.code
    assert status not in (0, None)
    return status, capsys.readouterr().err


def test_unknown_scene_lists_the_known_ones(tmp_path, capsys):
    _, message = run_main_failing(["render", "no_such_scene", "--integrator", "path",
                                   "--out", str(tmp_path / "a")], capsys)
    assert "unknown scene 'no_such_scene'" in message and "known scenes" in message
    _, message = run_main_failing(["render", str(tmp_path / "missing.xml"), "--integrator", "path",
                                   "--out", str(tmp_path / "a")], capsys)
    assert "missing.xml" in message and "not found" in message


def test_unknown_integrator_is_named(scene_file, tmp_path, capsys):
    _, message = run_main_failing(["render", str(scene_file), "--integrator", "no_such_integrator",
                                   "--out", str(tmp_path / "a")], capsys)
    assert "unknown integrator 'no_such_integrator'" in message and "path" in message
    _, message = run_main_failing(["render", str(scene_file), "--integrator", "sphere",
                                   "--out", str(tmp_path / "a")], capsys)
    assert "not an integrator" in message
    _, message = run_main_failing(["render", str(scene_file), "--integrator", "path",
                                   "--param", "max_depht=3", "--out", str(tmp_path / "a")], capsys)
    assert "max_depht" in message
    assert not list(tmp_path.glob("a.*"))


def test_unwritable_out_fails_before_rendering(scene_file, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    _, message = run_main_failing(["render", str(scene_file), "--integrator", "path",
                                   "--out", str(blocker / "img")], capsys)
    assert "cannot write --out" in message and "a_file" in message


@pytest.mark.parametrize("argv_tail", [["--resolution", "16"], ["--resolution", "0x4"], ["--spp", "0"],
                                       ["--param", "max_depth"], ["--param", "type=path"]])
def test_malformed_options_are_usage_errors(scene_file, tmp_path, capsys, argv_tail):
    status, _ = run_main_failing(["render", str(scene_file), "--integrator", "path",
                                  "--out", str(tmp_path / "a"), *argv_tail], capsys)
    assert status == 2


def test_param_values_are_typed():
    assert [parse_value(v) for v in ("8", "-2", "0.5", "1e3", "true", "False", "sobol")] == \
        [8, -2, 0.5, 1000.0, True, False, "sobol"]
    assert isinstance(parse_value("8"), int)


def test_an_error_raised_while_rendering_is_shown_by_its_root_cause(scene_file, tmp_path):
    """``mi.render`` wraps a plugin's exception in 'error while performing a custom
    differentiable operation (see above)': the CLI prints the cause in one line, exit 2 for
    bad input (volume photons asked of a scene without a medium)."""
    result = run_cli("render", str(scene_file), "--integrator", "nlvrl_vpm", "--resolution", "4x4",
                     "--param", "components=volume", "--out", str(tmp_path / "x"))
    assert result.returncode == 2, result.stderr
    error_lines = [line for line in result.stderr.splitlines() if "error:" in line]
    assert len(error_lines) == 1 and "medium" in error_lines[0], result.stderr
    assert "custom differentiable operation" not in result.stderr
    assert "Traceback" not in result.stderr
    debug = run_cli("render", str(scene_file), "--integrator", "nlvrl_vpm", "--resolution", "4x4",
                    "--param", "components=volume", "--out", str(tmp_path / "x"), "--debug")
    assert debug.returncode == 2 and "Traceback" in debug.stderr


def test_mitsuba_warnings_go_to_stderr_and_stdout_is_the_record(tmp_path):
    """The laser tank has no diffuse surface: the photon pass warns that two maps stay empty;
    the warnings are on stderr, stdout is exactly one JSON record."""
    result = run_cli("render", "laser", "--integrator", "nlvrl_vpm", "--resolution", "4x4",
                     "--param", "volume_photons=2000", "--out", str(tmp_path / "laser"))
    assert result.returncode == 0, result.stderr
    assert "stays empty" in result.stderr
    record = json.loads(result.stdout)
    assert record["integrator"] == "nlvrl_vpm"


def test_seed_seeds_the_photon_pass_too(tmp_path):
    """nlvrl_vpm with --seed: equal seeds give equal images, other seeds other photon maps
    (the image differs also where the camera sampler does not matter: the map's photons)."""
    def mean(seed, name):
        result = run_cli("render", "laser", "--integrator", "nlvrl_vpm", "--resolution", "8x8", "--seed", str(seed),
                         "--param", "volume_photons=3000", "--out", str(tmp_path / name))
        assert result.returncode == 0, result.stderr
        return json.loads(result.stdout)
    first, again, other = mean(1, "a"), mean(1, "b"), mean(2, "c")
    assert first["params"]["seed"] == 1 and other["params"]["seed"] == 2
    assert first["image_mean"] == again["image_mean"] != other["image_mean"]


def test_volpath_warns_when_it_can_hit_no_emitter(tmp_path):
    result = run_cli("render", "laser", "--integrator", "nlvrl_volpath", "--resolution", "4x4",
                     "--out", str(tmp_path / "black"))
    assert result.returncode == 0 and "delta emitter" in result.stderr, result.stderr


@pytest.mark.parametrize("seed", ["99999999999999", "-1", "seven"])
def test_a_seed_beyond_32_bits_is_refused_with_exit_2_naming_it(scene_file, tmp_path, capsys, seed):
    """It ended in a raw traceback inside the render."""
    status, message = run_main_failing(["render", str(scene_file), "--integrator", "path", "--seed", seed,
                                        "--out", str(tmp_path / "a")], capsys)
    assert status == 2 and "--seed" in message and "[0, 4294967295]" in message and "Traceback" not in message
    assert not list(tmp_path.glob("a.*"))
