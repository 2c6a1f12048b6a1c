"""``broach tune``: a short sweep from the command line, its files, its throughput and its
option checks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller_fw.config_file import load_config
from tools.cli import main


def test_tune_command_writes_the_tuned_file_and_resumes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["tune", "--controller", "pid", "--budget", "5", "--scenarios", "1",
            "--stroke-mm", "200", "--workers", "1", "--out", str(tmp_path)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "pid: objective" in out and "tuned configuration" in out
    assert "Throughput: 5 scenario run(s) executed (0 from the cache" in out
    assert "runs/min per core" in out
    assert load_config(tmp_path / "pid.toml").controller.type == "pid"
    for name in ("cache.jsonl", "sweep.json", "tune-report.json", "tune-report.md"):
        assert (tmp_path / name).is_file()
    rate = json.loads((tmp_path / "tune-report.json").read_text())["throughput"]
    assert (rate["runs_executed"], rate["runs_cached"], rate["workers"]) == (5, 0, 1)
    for key in ("wall_s", "runs_cpu_s", "runs_wall_s", "runs_per_min_wall",
                "runs_per_min_per_worker_wall", "runs_per_min_per_core_cpu"):
        assert rate[key] > 0, key
    assert main([*args, "--resume"]) == 0
    out = capsys.readouterr().out
    assert "0 runs executed" in out and "0 scenario run(s) executed (5 from the cache" in out
    rate = json.loads((tmp_path / "tune-report.json").read_text())["throughput"]
    assert (rate["runs_executed"], rate["runs_cached"]) == (0, 5)
    assert rate["runs_per_min_wall"] is None and rate["runs_per_min_per_core_cpu"] is None


@pytest.mark.parametrize(("extra", "message"), [
    (["--resume"], "--resume needs --out"),
    (["--scheduler", "tcp://localhost:1"], "--scheduler needs --engine dask"),
])
def test_tune_command_names_bad_options(extra: list[str], message: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "--workers", "1", *extra]) == 2
    assert message in capsys.readouterr().err


def test_tune_command_refuses_a_small_budget(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["tune", "--budget", "4"])
    assert "budget must be >= 5" in capsys.readouterr().err
