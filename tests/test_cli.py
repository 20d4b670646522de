"""The command line (hrqp.cli): version, typed errors; the README's commands are in
test_readme.py."""

from __future__ import annotations

import pytest

from hrqp import __version__
from hrqp.cli import main


def test_cli_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_cli_reports_typed_errors(capsys):
    assert main(["urdf", "planar", "--links", "0"]) == 2
    assert "error" in capsys.readouterr().err
