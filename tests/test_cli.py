"""The ``broach`` command line: help, bad options, the bench run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tools.cli import main


def test_help_lists_the_subcommands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    assert "bench" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["bench", "--seed", "x"], "seed must be an integer"),
        (["bench", "--stroke-mm", "2000"], "a 2000 mm stroke: axis main: moves: cut to 2.0 m "
                                           "is outside soft_limits_m (-0.003, 1.238)"),
        (["bench", "--stroke-mm", "-3"], "stroke-mm must be > 0"),
        (["bench", "--machine", "/nonexistent.toml"], "cannot read the machine description"),
        (["bench", "--cut-speed", "-5"], "cut-speed must be > 0"),
        (["bench", "--duration", "nan"], "duration must be > 0"),
        (["bench", "--log-format", "csv"], "invalid choice"),
        (["bench", "--bogus"], "unrecognized arguments"),
        ([], "required"),
    ],
)
def test_bad_options_exit_2_with_a_message_naming_them(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        code = main(argv)  # refused by the command
    except SystemExit as exit_info:  # refused by argparse
        code = int(exit_info.code or 0)
    assert code == 2
    err = capsys.readouterr().err
    assert message in err
    assert f"broach {argv[0]}: error:" in err if argv else "broach: error:" in err


def test_bench_prints_the_table_and_writes_the_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "tools.cli", "bench", "--out", str(out), "--stroke-mm", "80",
         "--stroke-only",
         "--log-format", "both"],
        capture_output=True, text=True, timeout=600, check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "cut speed mean" in done.stdout
    assert "lockstep speed" in done.stdout
    assert json.loads((out / "summary.json").read_text())["faults"] == []
    assert (out / "can.log").stat().st_size > 0
    assert (out / "can.blf").stat().st_size > 0
