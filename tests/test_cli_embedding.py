"""`exampc embedding`, run as a user runs it."""

import subprocess
import sys

from click.testing import CliRunner
from exampc.cli import main


def test_embedding_prints_the_paper_dimensionality_report():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "exampc.cli",
            "embedding",
            "--horizon",
            "7",
            "--sections",
            "3",
            "--order",
            "4",
            "--step",
            "0.02",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "15 coefficients instead of 350 samples per variable (95.71 % fewer)" in out


def test_embedding_writes_a_png_plot(tmp_path):
    target = tmp_path / "embedding.png"
    result = CliRunner().invoke(main, ["embedding", "--plot", str(target)])
    assert result.exit_code == 0, result.output
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert target.stat().st_size > 10_000


def test_embedding_refuses_a_bad_layout_without_a_traceback():
    result = CliRunner().invoke(main, ["embedding", "--horizon", "-3"])
    assert result.exit_code == 2
    assert "horizon must be a positive number of seconds" in result.output
    assert "Traceback" not in result.output
