"""The thesis's headline configuration against the thesis's own code (issue 19's table).

Laser tank, 256², 1 spp, multiple scattering, 16k VRLs (VPM: 100k photons),
defaults unless named. Each figure is the wall time of one render after a
warm-up render at another resolution (32²), so a compile counts if one
happens; ``compile_s`` and ``kernels_compiled`` of the timed render are
beside it. The baseline is the thesis's C++ code timed on this machine kind
(issue 19, ``docs/design.md`` §10): a published number, not one of this run.
"""
from nlvrl.bench import Figure, benchmark, timed_laser_render

THESIS_CODE = "the thesis's C++ code on this machine kind (issue 19)"
VRL = {"type": "nlvrl_vrl", "vrl_count": 16_000, "components": "multiple"}
NO_INDIRECT_BEAMS = {"indirect_beam_count": 0}
#: (name, integrator properties, thesis code's seconds)
CONFIGS = (
    ("vpm_100k", {"type": "nlvrl_vpm", "volume_photons": 100_000, "components": "multiple"}, 59.0),
    ("lc_linear", {**VRL, "lightcut": "deterministic", "camera_rays": "linear"}, 36.6),
    ("slc_linear", {**VRL, "lightcut": "stochastic", "camera_rays": "linear"}, 19.3),
    ("lc_curved", {**VRL, "lightcut": "deterministic"}, 1717.0),
    ("alc_curved", {**VRL, "lightcut": "deterministic", "query": "atomic"}, 268.0),
)


@benchmark("thesis_table")
def thesis_table():
    for name, props, thesis_s in CONFIGS:
        variants = [(name, props)]
        if props["type"] == "nlvrl_vrl":
            variants.append((f"{name}_without_indirect_beams", {**props, **NO_INDIRECT_BEAMS}))
        for label, variant in variants:
            timed_laser_render(variant, 32)
            wall_s, record = timed_laser_render(variant, 256)
            extra = {key: record.get(key) for key in ("trace_s", "build_s", "render_s", "compile_s",
                                                      "kernels_compiled", "mean_cut_size", "pair_evaluations")}
            yield Figure(f"thesis_table.{label}", wall_s, "s", THESIS_CODE, thesis_s,
                         {**extra, "speed_up": thesis_s / wall_s})
