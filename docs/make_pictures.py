"""Pictures of the marcher and of nlvrl_volpath, written next to this script.

    python docs/make_pictures.py [--quick]

- ``laser_path.png``: side view (x–y) of the laser ray of ``scenes.laser()``
  traced by the marcher (σt = 0: refraction and mirrors only), against the
  straight ray of a constant index.
- ``cornell_preview.png``: ``nlvrl_volpath`` in the Cornell box with the
  index falling from 1.0 (bottom) to 0.75 (top), beside the constant index.
- ``mirage_preview.png``: ``nlvrl_volpath`` over the mirage sky (no fog) with
  straight rays, with the thesis's linear profile (the horizon looms, nothing
  inverts) and with the ``inferior`` profile (an inverted copy of the ridge
  below the horizon).

``--quick`` renders at a quarter of the samples (to check the script).
"""
import argparse
import dataclasses
import pathlib
import time

import numpy as np

import nlvrl  # noqa: F401  (variant and plugins before mitsuba)
import drjit as dr
import mitsuba as mi
from matplotlib import pyplot as plt

from nlvrl import scenes
from nlvrl.io import save_panels
from nlvrl.media import marcher
from nlvrl.media.nonlinear import scene_medium

HERE = pathlib.Path(__file__).resolve().parent
MAX_EVENTS = 4000


@dataclasses.dataclass
class PathRecord:
    count: mi.UInt32  # pieces recorded


def trace_laser(scene_dict):
    """End points of every straight piece of the laser ray, and the event kinds.

    The medium gets σt = 0, so the ray only refracts and reflects off the
    mirrors (surfaces reflect specularly) until it leaves the scene.
    """
    scene_dict = {**scene_dict, "medium": {**scene_dict["medium"], "sigma_t": 0.0}}
    scene = mi.load_dict(scene_dict)
    laser = scene_dict["laser"]
    origin = mi.Point3f(*[float(v) for v in laser["origin"]])
    direction = dr.normalize(mi.Vector3f(*[float(v) for v in laser["direction"]]))
    points = [dr.zeros(mi.Float, MAX_EVENTS) for _ in range(3)]
    kinds = dr.zeros(mi.UInt32, MAX_EVENTS)

    def on_event(event, state, sampler):
        length = dr.select(dr.isfinite(event.length), event.length, 500.0)  # draw escapes 500 units long
        end = event.origin + event.direction * length
        for a in range(3):
            dr.scatter(points[a], end[a], state.count)
        dr.scatter(kinds, event.kind, state.count)
        state.count += 1
        n = event.si.n
        mirrored = event.direction - 2.0 * dr.dot(event.direction, n) * n
        return state, mirrored, state.count < MAX_EVENTS

    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, 1)
    state, _ = marcher.march(scene, scene_medium(scene), origin, direction, mi.Bool(False), sampler, on_event,
                             PathRecord(dr.zeros(mi.UInt32, 1)))
    count = int(state.count[0])
    ends = np.stack([np.array(p)[:count] for p in points], axis=1)
    start = np.array([laser["origin"]], float)
    return np.concatenate([start, ends]), np.array(kinds)[:count]


def laser_figure(path):
    curved, curved_kinds = trace_laser(scenes.laser())
    straight, _ = trace_laser(scenes.laser(nonlinear=False))
    (x0, y0, _), (x1, y1, _) = scenes.LASER_BOX
    fig, ax = plt.subplots(figsize=(8, 3.9))
    ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=True, color="#dfeaf5", zorder=0,
                               label="medium: n = 1.0 (bottom) to 0.95 (top), 640 layers"))
    ax.plot([-400, 400], [-149.1, -149.1], color="0.3", lw=3, label="mirrors")
    ax.plot([399.9, 399.9], [-150, 150], color="0.3", lw=3)
    ax.plot(straight[:, 0], straight[:, 1], "--", color="0.55", lw=1, label="constant index (straight)")
    ax.plot(curved[:, 0], curved[:, 1], color="#1a9a1a", lw=1.5, label="layered index (marcher)")
    hits = curved[1:][curved_kinds == marcher.SURFACE]
    ax.plot(hits[:, 0], hits[:, 1], "o", color="#1a9a1a", ms=4)
    faces = int(np.count_nonzero(curved_kinds == marcher.FACE))
    ax.set_title(f"Laser tank, side view: {faces} index faces crossed, reflections off wall and floor",
                 fontsize=10)
    ax.set_xlim(-850, 520)
    ax.set_ylim(-175, 200)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    fig.legend(loc="lower center", ncol=2, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return faces, hits


def render(scene_dict, spp):
    scene = mi.load_dict(scene_dict)
    start = time.perf_counter()
    image = mi.render(scene, integrator=mi.load_dict({"type": "nlvrl_volpath"}), spp=spp, seed=1)
    image = np.array(image)
    return image, time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a quarter of the samples")
    args = parser.parse_args(argv)
    scale = 4 if args.quick else 1

    faces, hits = laser_figure(HERE / "laser_path.png")
    print(f"laser_path.png: {faces} FACE events, mirror hits at {np.round(hits[:, :2], 1).tolist()}")

    spp = 512 // scale
    cornell = [render(scenes.cornell(resolution=(128, 128), nonlinear=nonlinear), spp) for nonlinear in (True, False)]
    save_panels(HERE / "cornell_preview.png", [image for image, _ in cornell],
                [f"index 1.0 → 0.75 (curved rays), {spp} spp", f"constant index (straight rays), {spp} spp"],
                columns=2, panel_width=3.2)
    print("cornell_preview.png: render times " + ", ".join(f"{t:.1f} s" for _, t in cornell))

    spp = 64 // scale
    variants = [({"nonlinear": False}, "constant index: straight rays"),
                ({"profile": "linear"}, "linear profile 1.03 → 1.0 (thesis): the horizon looms"),
                ({"profile": "inferior"}, "'inferior' profile (hot layer below): inverted ridge")]
    mirage = [render(scenes.mirage(resolution=(320, 120), fog=False, **kwargs), spp) for kwargs, _ in variants]
    save_panels(HERE / "mirage_preview.png", [image for image, _ in mirage], [title for _, title in variants],
                columns=1, panel_width=6.4)
    print("mirage_preview.png: render times " + ", ".join(f"{t:.1f} s" for _, t in mirage))


if __name__ == "__main__":
    main()
