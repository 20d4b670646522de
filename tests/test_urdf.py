"""URDF generators (hrqp.urdf) and the committed robots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hrqp import Arm, errors
from hrqp.cli import main
from hrqp.urdf import planar_urdf, snake_urdf

ROBOTS = Path(__file__).resolve().parent.parent / "robots"


@pytest.mark.parametrize("n", [10, 20])
def test_committed_robots_regenerate_identically(n, tmp_path):
    out = tmp_path / f"planar{n}.urdf"
    assert main(["urdf", "planar", "--links", str(n), "--link-length", "0.5", "-o", str(out)]) == 0
    assert out.read_text() == (ROBOTS / f"planar{n}.urdf").read_text()
    assert out.read_text() == planar_urdf(n, 0.5)


def test_committed_robot_is_the_papers_arm():
    arm = Arm.from_urdf(ROBOTS / "planar20.urdf")
    assert (arm.nv, arm.task_dim) == (20, 2)
    np.testing.assert_allclose(arm.tip_position(np.zeros(20)), [10.0, 0.0], atol=1e-12)
    lengths = np.linalg.norm(np.diff(arm.points(np.full(20, 0.3)), axis=0), axis=1)
    np.testing.assert_allclose(lengths, 0.5, atol=1e-12)


def test_snake_geometry_and_limits():
    arm = Arm.snake(6, 0.25, lower=-1.0, upper=1.2, velocity=3.0)
    assert arm.task_dim == 3
    np.testing.assert_allclose(arm.position_lower, -1.0)
    np.testing.assert_allclose(arm.position_upper, 1.2)
    np.testing.assert_allclose(arm.velocity_limit, 3.0)
    assert 'axis xyz="0 1 0"' in snake_urdf(2)


def test_generator_rejects_bad_parameters():
    with pytest.raises(errors.ParameterError):
        planar_urdf(0)
    with pytest.raises(errors.ParameterError):
        planar_urdf(3, -0.5)
    with pytest.raises(errors.ParameterError):
        planar_urdf(3, lower=1.0, upper=0.0)
