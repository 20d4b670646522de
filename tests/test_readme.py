"""The README's commands, run as a newcomer would: the installed ``hrqp`` from a folder outside
the repository (shortened where the command takes a length)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"

COMMANDS = {
    "paper": ["paper", "--out", "out/paper", "--quick", "--no-gif"],
    "run": ["run", "limits10", "--out", "out/run", "--duration-factor", "0.05", "--no-gif"],
    "compare-laws": ["compare-laws", "experiments/limits10.toml", "--steps", "10"],
    "compare": [
        "compare",
        "--scenario",
        "limits10",
        "--solvers",
        "osqp,clarabel",
        "--links",
        "10,20",
        "--duration-factor",
        "0.05",
        "--quiet",
    ],
    "sweep": ["sweep", "--scenes", "1", "--links", "6,8", "--duration", "0.3", "--workers", "0"],
    "urdf": ["urdf", "planar", "--links", "3", "--link-length", "0.5", "-o", "arm.urdf"],
    "demo": ["demo", "--out", "out/demo", "--loops", "1"],
}
"""Every subcommand of the README's command table, with short lengths."""


def hrqp(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """The installed console script (``python -m hrqp.cli`` where it is not on the PATH)."""
    script = shutil.which("hrqp")
    command = [script] if script else [sys.executable, "-m", "hrqp.cli"]
    return subprocess.run(
        [*command, *args], cwd=cwd, capture_output=True, text=True, timeout=300, check=False
    )


SERVED = {"serve"}
"""Table commands that run until stopped: their runs are tests/test_servo_example.py's and
tests/test_service_view.py's (started, used, stopped by SIGINT)."""


def test_the_readme_lists_every_command_here():
    table = re.findall(r"^\| `hrqp ([a-z-]+)", README.read_text(), flags=re.MULTILINE)
    assert set(table) == set(COMMANDS) | SERVED


@pytest.mark.parametrize("name", list(COMMANDS))
def test_readme_command_runs_outside_the_repository(name, tmp_path):
    done = hrqp(*COMMANDS[name], cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    written = {p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()}
    assert not any(p.startswith("docs/") for p in written)
    if name == "paper":
        assert "out/paper/summary.md" in written
    if name == "compare":
        assert "out/compare/solver_comparison.md" in written


def test_unknown_solver_fails_at_once(tmp_path):
    done = hrqp("sweep", "--scenes", "1", "--controllers", "qp:nosuch", cwd=tmp_path)
    assert done.returncode == 2
    assert "nosuch" in done.stderr
    assert "not installed" in done.stderr


def test_help_shows_defaults_and_choices(tmp_path):
    done = hrqp("sweep", "--help", cwd=tmp_path)
    assert "(default: 20)" in done.stdout
    assert "point" in done.stdout
    assert "box" in done.stdout


def test_readme_python_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)
    assert blocks
    namespace: dict = {}
    for i, block in enumerate(blocks):  # later blocks may use names of earlier ones
        exec(compile(block, f"README.md python block {i}", "exec"), namespace)
        if i == 0:  # the planar example's step, integrated on the manifold
            assert np.isfinite(namespace["q1"]).all()
    panda, q, qp = namespace["panda"], namespace["q"], namespace["qp"]  # the real-arm example
    qdot = qp.step(q, panda.tip_position(q) + [0.05, 0.0, 0.0], 0.01)
    assert np.isfinite(qdot).all()
    assert (np.abs(qdot) <= panda.velocity_limit + 1e-9).all()
