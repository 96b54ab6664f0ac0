"""Ctrl-C during a sweep run as a user runs it, in a process of its own: the rows
finished before it are kept, the summary is written, and ``--resume`` renders
only the rest (the in-process cases: ``tests/test_experiments.py``)."""
import json
import signal
import subprocess
import sys
import time

import pytest

SMALL_VPM_EXPERIMENT = """
from nlvrl.experiments.config import VPM, Experiment, Reference, geometric
QUICK = Experiment(name="small", scene="laser", resolution=(32, 32), methods=(VPM,),
                   references=(Reference(VPM, spp=2, count_factor=2, note="VPM at twice the largest count"),),
                   plugin_params={"nlvrl_vpm": {"components": "multiple", "global_photons": 0,
                                                "caustic_photons": 0}},
                   counts={"volume_photons": geometric(2000, 32_000, 2)}, warm_up=False)
PRESETS = {"full": QUICK, "default": QUICK, "quick": QUICK}
"""


@pytest.mark.slow
def test_ctrl_c_stops_the_sweep_keeps_the_rows_and_resume_finishes_it(tmp_path):
    """SIGINT to a running sweep (a small VPM experiment file of five points, in a process of
    its own) once two rows exist: exit 130, the rows kept and complete, the summary written;
    ``--resume`` then renders only the rest, no row twice."""
    experiment = tmp_path / "small_vpm.py"
    experiment.write_text(SMALL_VPM_EXPERIMENT)
    out = tmp_path / "small"
    command = [sys.executable, "-m", "nlvrl.experiments", str(experiment), "--quick", "--out", str(out),
               "--no-progress"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = out / "results.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and process.poll() is None:
        if results.is_file() and len(results.read_text().splitlines()) >= 2:
            break
        time.sleep(0.1)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 130, stderr[-3000:]
    kept = [json.loads(line) for line in results.read_text().splitlines()]
    assert 2 <= len(kept) and (out / "summary.md").is_file()
    total = len(json.loads((out / "config.json").read_text())["points"])
    assert len(kept) < total, "the sweep finished before the interrupt: the test saw nothing"
    resumed = subprocess.run(command + ["--resume"], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    keys = [json.loads(line)["key"] for line in results.read_text().splitlines()]
    assert len(keys) == len(set(keys)) == total
