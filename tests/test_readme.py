"""The README's own-mesh example runs as printed, and its set-up commands are the CI's."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_own_mesh_example_runs_and_balances(tmp_path):
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    proc = subprocess.run([sys.executable, "-c", blocks[0]], capture_output=True, text=True, timeout=600,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    found = re.search(r"contact force ([\d.]+) N over ([\d.]+) mm\^2, peak pressure ([\d.]+) MPa", proc.stdout)
    assert found, proc.stdout
    force, area, peak = (float(g) for g in found.groups())
    assert abs(force - 20.0) < 0.05  # the contact carries the 20 N load (tolerance 1e-4 of the load, printed to 0.01 N)
    assert 36.0 <= area <= 64.0  # the 6 x 6 mm indenter's footprint, with its edge nodes' tributary areas
    assert peak > force / area
    assert (tmp_path / "two_parts.vtu").exists()


def test_the_readme_test_command_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "pip install -e '.[test]' && python -m pytest -q" in readme
    assert "python -m pip install --quiet -e '.[test]'" in ci and "python -m pytest -q" in ci
