"""The evaluation cache: every finished run, appended to a JSON-lines file as it arrives.

The cache is the tuner's checkpoint. It is keyed by content (controller, the full parameter
set, the scenario), so a resumed sweep that proposes a point already run takes its metrics
from the file instead of running it again, and a cache can never give a run's figures to a
different run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import IO

from tools.errors import ToolError
from tools.tuning.objective import RunMetrics, RunTask

FORMAT = "broach-tuning-cache"
VERSION = 1


class CacheError(ToolError, ValueError):
    """The cache file is not one this version wrote."""


def task_key(task: RunTask) -> str:
    """The content key of a run: controller, every parameter (repr) and the scenario."""
    return f"{task.controller}|{task.params!r}|{task.scenario.key()}"


class EvaluationCache:
    """Metrics of finished runs by task key, mirrored to a JSON-lines file.

    Args:
        path: the file; None keeps the cache in memory only.
        resume: read the runs already in the file (True) or start it afresh (False).
    """

    def __init__(self, path: Path | None = None, resume: bool = False) -> None:
        self.path = path
        self._runs: dict[str, RunMetrics] = {}
        self._file: IO[str] | None = None
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        if resume and path.exists():
            self._read(path)
        # Rewritten whole and swapped in: a line cut short by an interruption does not stay.
        entries = [{"format": FORMAT, "version": VERSION}]
        entries += [{"key": k, "metrics": m.to_json()} for k, m in self._runs.items()]
        fresh = path.with_name(path.name + ".tmp")
        fresh.write_text("".join(json.dumps(e) + "\n" for e in entries), encoding="utf-8")
        os.replace(fresh, path)
        self._file = path.open("a", encoding="utf-8")

    def _read(self, path: Path) -> None:
        lines = path.read_text(encoding="utf-8").splitlines()
        if not lines:
            return
        header = json.loads(lines[0])
        if header.get("format") != FORMAT or header.get("version") != VERSION:
            raise CacheError(f"{path}: not a {FORMAT} version {VERSION} file")
        for number, line in enumerate(lines[1:], start=2):
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                if number == len(lines):
                    break  # a line cut short by an interruption: that run is simply redone
                raise CacheError(f"{path}:{number}: not valid JSON") from None
            self._runs[entry["key"]] = RunMetrics.from_json(entry["metrics"])

    def _write(self, entry: dict[str, object]) -> None:
        if self._file is not None:
            self._file.write(json.dumps(entry) + "\n")
            self._file.flush()

    def __len__(self) -> int:
        return len(self._runs)

    def get(self, key: str) -> RunMetrics | None:
        """The metrics of a run already done, or None."""
        return self._runs.get(key)

    def put(self, key: str, metrics: RunMetrics) -> None:
        """Record a finished run (and append it to the file)."""
        self._runs[key] = metrics
        self._write({"key": key, "metrics": metrics.to_json()})

    def close(self) -> None:
        """Close the file."""
        if self._file is not None:
            self._file.close()
            self._file = None
