"""nlvrl.io: exact EXR round trips, sRGB PNG values, and refusals of bad input."""
import os

import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant set-up before mitsuba)
import mitsuba as mi
from matplotlib import image as mpl_image

from nlvrl import io

METADATA = {"integrator": "nlvrl_vrl", "params": {"vrl_count": 16384, "lightcut_error": 0.02,
                                                  "atomic": True, "name": "laser ü"},
            "spp": 4, "seed": 7, "timings": {"render_s": 0.1 + 0.2, "total_s": 1e-300},
            "counts": [1, 2, 3], "nothing": None}


def srgb_reference(linear):
    """The sRGB transfer function (IEC 61966-2-1), written out as an oracle."""
    linear = np.asarray(linear, dtype=np.float64)
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.abs(linear) ** (1 / 2.4) - 0.055)


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_exr_round_trip_is_exact(tmp_path, channels):
    rng = np.random.default_rng(1)
    # Values across many binades, negatives and exact zeros: any lossy step shows.
    image = (rng.standard_normal((5, 7, channels)) * 10.0 ** rng.integers(-30, 30, (5, 7, channels)))
    image = image.astype(np.float32)
    image[0, 0] = 0.0
    path = io.write_exr(tmp_path / "img.exr", image, METADATA)
    read, metadata = io.read_exr(path)
    assert read.dtype == np.float32 and read.shape == image.shape
    assert np.array_equal(read.view(np.uint32), image.view(np.uint32))
    assert metadata == METADATA


def test_exr_round_trip_of_a_mitsuba_render(tmp_path):
    scene_dict = mi.cornell_box()
    scene_dict["sensor"]["film"].update(width=16, height=16)
    image = mi.render(mi.load_dict(scene_dict), spp=4)
    assert isinstance(image, mi.TensorXf)
    metadata = {"integrator": "path", "spp": 4, "seed": 0}
    path = io.write_exr(tmp_path / "cornell.exr", image, metadata)
    read, read_metadata = io.read_exr(path)
    assert np.array_equal(read, np.array(image)) and read.shape == (16, 16, 3)
    assert read_metadata == metadata


def test_grey_images_read_back_with_a_channel_axis(tmp_path):
    grey = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    read, metadata = io.read_exr(io.write_exr(tmp_path / "grey.exr", grey))
    assert read.shape == (3, 4, 1) and np.array_equal(read[:, :, 0], grey)
    assert metadata == {}


def test_metadata_must_be_json(tmp_path):
    with pytest.raises(ValueError, match="JSON"):
        io.write_exr(tmp_path / "a.exr", np.zeros((2, 2, 3)), {"bad": object()})
    with pytest.raises(ValueError, match="JSON"):
        io.write_exr(tmp_path / "a.exr", np.zeros((2, 2, 3)), {"ratio": float("nan")})
    assert not (tmp_path / "a.exr").exists()


def test_png_has_the_size_and_srgb_values(tmp_path):
    linear = np.array([0.0, 0.001, 0.0031308, 0.05, 0.18, 0.5, 0.9, 1.0, 4.0, -0.5])
    image = np.stack([linear, linear * 0.5, np.full_like(linear, 0.25)], axis=-1)[np.newaxis]
    image = np.repeat(image, 2, axis=0)  # 2 × 10 pixels
    path = io.write_png(tmp_path / "img.png", image)
    pixels = mpl_image.imread(path)
    assert pixels.shape[:2] == (2, 10)
    written = np.round(pixels[:, :, :3] * 255).astype(int)
    expected = np.round(np.clip(srgb_reference(image.astype(np.float32)), 0, 1) * 255).astype(int)
    assert np.array_equal(written, expected)
    assert written[0, 4, 0] == 118 and written[0, 5, 0] == 188  # 0.18 → 118, 0.5 → 188
    assert written[0, 8, 0] == 255 and written[0, 9, 0] == 0  # clipped


def test_png_exposure_scales_in_stops(tmp_path):
    image = np.full((3, 4, 3), 0.125, dtype=np.float32)
    brighter = mpl_image.imread(io.write_png(tmp_path / "e.png", image, exposure=2.0))
    assert np.all(np.round(brighter[:, :, :3] * 255) == np.round(srgb_reference(0.5) * 255))


def test_save_render_writes_both_files(tmp_path):
    image = np.full((4, 6, 3), 0.5, dtype=np.float32)
    exr, png = io.save_render(tmp_path / "sub" / "run.v2", image, {"spp": 1})
    assert exr == tmp_path / "sub" / "run.v2.exr" and png == tmp_path / "sub" / "run.v2.png"
    assert io.read_exr(exr)[1] == {"spp": 1}
    assert mpl_image.imread(png).shape[:2] == (4, 6)
    assert sorted(os.listdir(tmp_path / "sub")) == ["run.v2.exr", "run.v2.png"]  # no temporaries left


def test_non_finite_images_are_refused_with_the_pixel_count(tmp_path):
    image = np.ones((4, 4, 3), dtype=np.float32)
    image[0, 0, 1] = np.nan
    image[2, 3, 0] = np.inf
    image[2, 3, 2] = -np.inf  # same pixel: counted once
    for write in (io.write_exr, io.write_png):
        with pytest.raises(ValueError, match="2 of 16 pixels"):
            write(tmp_path / "bad.out", image)
    with pytest.raises(ValueError, match="2 of 16 pixels"):
        io.save_render(tmp_path / "bad", image, {})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("shape", [(4,), (4, 4, 2), (4, 4, 5), (2, 4, 4, 3), (0, 4, 3)])
def test_wrong_shapes_are_refused(tmp_path, shape):
    with pytest.raises(ValueError, match="shape"):
        io.write_exr(tmp_path / "a.exr", np.zeros(shape))


def test_unwritable_paths_raise_naming_the_path(tmp_path):
    image = np.zeros((2, 2, 3), dtype=np.float32)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(OSError, match="a_file"):
        io.write_exr(blocker / "sub" / "img.exr", image)  # parent cannot be created
    with pytest.raises(IsADirectoryError, match="folder"):
        io.write_exr(tmp_path, image)
    with pytest.raises(OSError, match="a_file"):
        io.save_render(blocker / "img", image, {})


def test_read_only_folder_raises(tmp_path, monkeypatch):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    if os.geteuid() == 0:
        # Root may write anywhere; answer the permission check as for a user.
        monkeypatch.setattr(io.os, "access", lambda path, mode: False)
    try:
        with pytest.raises(PermissionError, match="ro"):
            io.write_png(folder / "img.png", np.zeros((2, 2, 3)))
    finally:
        folder.chmod(0o755)


def test_reading_a_missing_or_foreign_file_raises(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.exr"):
        io.read_exr(tmp_path / "missing.exr")
    fake = tmp_path / "fake.exr"
    fake.write_text("not an EXR")
    with pytest.raises(OSError, match="fake.exr"):
        io.read_exr(fake)


def test_save_panels_writes_one_figure(tmp_path):
    images = [np.full((8, 12, 3), v, np.float32) for v in (0.1, 0.5, 1.0)]
    path = tmp_path / "panels.png"
    io.save_panels(path, images, ["a", "b", "c"], columns=2)
    from matplotlib import image as mpl_image
    figure = mpl_image.imread(path)
    assert figure.ndim == 3 and figure.shape[0] > 50 and figure.shape[1] > 50
