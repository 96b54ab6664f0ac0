"""The README's Python example runs as written (in a scratch folder, where it writes its files)."""
import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_readme_python_example_runs_as_written(tmp_path):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "the README has no Python example"
    environment = {**os.environ, "PYTHONPATH": str(ROOT)}
    for block in blocks:
        result = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True,
                                timeout=300, env=environment)
        assert result.returncode == 0, result.stderr
    assert (tmp_path / "laser.exr").exists() and (tmp_path / "laser.png").exists()
