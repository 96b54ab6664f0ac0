"""Where the laser experiment's VRL error lies: edges or the medium's light.

    python docs/laser_error_split.py [FOLDER] [--edge-fraction F] [--write]

Reads a folder of ``python -m nlvrl.experiments laser`` (default
``results/laser``) and splits every VRL render's RMSE against its reference
into two sets of pixels, by the reference's luminance gradient:

- **edges**: the fraction F (default 0.1) of pixels with the steepest
  gradient: mostly the laser's line, where light scattered twice next to
  the beam peaks as 1/distance from it, and the tank's walls. At 1 spp a
  pixel there is one sample of that peak or step, and the 2-spp reference
  is itself aliased there: error that more VRLs do not remove;
- **medium**: every other pixel, the light that the VRLs carry.

For each method it prints the RMSE per VRL count on both sets and the fitted
log–log slope against the count, as a markdown table (``--write``: also to
``laser_error_split.md`` beside this script).
"""
import argparse
import collections
import pathlib

import numpy as np

from nlvrl import metrics
from nlvrl.experiments import store
from nlvrl.io import read_exr
from nlvrl.luminance import LUMINANCE

HERE = pathlib.Path(__file__).resolve().parent


def edge_mask(reference, fraction):
    """True on the ``fraction`` of pixels with the steepest luminance gradient of ``reference``."""
    gy, gx = np.gradient(reference[..., :3] @ np.asarray(LUMINANCE))
    steepness = np.hypot(gx, gy)
    return steepness >= np.quantile(steepness, 1.0 - fraction)


def slope(counts, errors):
    return float(np.polyfit(np.log(counts), np.log(errors), 1)[0])


def split_table(folder, fraction):
    references = store.load_references(folder)
    masks, images = {}, {}
    for group, provenance in references.items():
        images[group] = read_exr(folder / provenance["exr"])[0][..., :3]
        masks[group] = edge_mask(images[group], fraction)
    series = collections.defaultdict(list)
    for row in store.current_rows(folder, {p["key"] for p in references.values()}):
        if row["plugin"] != "nlvrl_vrl":
            continue
        group = row["camera_rays"]
        image, reference, edges = read_exr(folder / row["exr"])[0][..., :3], images[group], masks[group]
        series[f"{row['label']} ({group}), {row['spp']} spp"].append(
            (row["count"], metrics.rmse(image, reference), metrics.rmse(image[~edges], reference[~edges]),
             metrics.rmse(image[edges], reference[edges])))
    lines = [f"VRL RMSE against the reference, on all pixels, on the medium's and on the edges' "
             f"({fraction:.0%} steepest reference gradient); slopes are log–log fits against the VRL count.",
             "", "| method | VRLs | all | medium | edges | slope all | slope medium | slope edges |",
             "|---|---|---|---|---|---|---|---|"]
    for name, points in sorted(series.items()):
        if len({count for count, *_ in points}) < 2:
            continue   # one count: a point of the spp study, no slope
        points.sort()
        counts, *errors = (np.array(column) for column in zip(*points))
        slopes = [f"{slope(counts, e):+.2f}" for e in errors]
        for k, (count, *values) in enumerate(points):
            cells = " | ".join(f"{v:.3g}" for v in values)
            fits = " | ".join(slopes if k == 0 else [""] * len(slopes))
            lines.append(f"| {name if k == 0 else ''} | {count:,} | {cells} | {fits} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", default="results/laser", type=pathlib.Path,
                        help="a folder of 'python -m nlvrl.experiments laser' (default results/laser)")
    parser.add_argument("--edge-fraction", type=float, default=0.1,
                        help="fraction of pixels, steepest reference gradient first, counted as edges "
                             "(default 0.1), in (0, 1)")
    parser.add_argument("--write", action="store_true", help="also write laser_error_split.md beside this script")
    args = parser.parse_args(argv)
    if not 0.0 < args.edge_fraction < 1.0:
        parser.error(f"--edge-fraction: must be in (0, 1), got {args.edge_fraction}")
    table = split_table(args.folder, args.edge_fraction)
    print(table, end="")
    if args.write:
        (HERE / "laser_error_split.md").write_text(f"# laser — where the VRL error lies\n\nFrom "
                                                   f"`docs/laser_error_split.py`.\n\n{table}", encoding="utf-8")


if __name__ == "__main__":
    main()
