"""The short human summary at the end of a HIL run: target, tests, figures, fault table."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPORT_PATH = Path("reports") / "hil-summary.md"


@dataclass
class FaultRow:
    """One line of the fault table."""

    fault: str
    reaction: str
    bound: str
    measured: str
    ok: bool


@dataclass
class HilSummary:
    """Collects figures and fault rows while tests run; prints and writes them at the end."""

    target: str
    current_test: str = ""
    figures: list[tuple[str, str, float, str]] = field(default_factory=list)
    faults: list[FaultRow] = field(default_factory=list)

    def figure(self, name: str, value: float, unit: str = "") -> None:
        """A key figure of the run (shown with the test that measured it)."""
        self.figures.append((self.current_test, name, value, unit))

    def fault(self, fault: str, reaction: str, bound: str, measured: str, ok: bool) -> None:
        """A row of the fault table: what was injected, what followed, bound, measured."""
        self.faults.append(FaultRow(fault, reaction, bound, measured, ok))

    def lines(self, stats: dict[str, list[object]]) -> list[str]:
        """The summary as text lines."""
        counts = ", ".join(f"{len(stats.get(k, []))} {k}"
                           for k in ("passed", "failed", "skipped", "error") if stats.get(k))
        out = [f"HIL run on the {self.target} rig: {counts or 'nothing ran'}"]
        if self.figures:
            out.append("")
            out.append("key figures:")
            for test, name, value, unit in self.figures:
                short = test.split("::")[-1]
                out.append(f"  {name:44s} {value:12.4f} {unit:6s} ({short})")
        if self.faults:
            out.append("")
            out.append("fault table:")
            out.append(f"  {'fault':28s} | {'reaction':46s} | {'bound':22s} | measured")
            out.append("  " + "-" * 130)
            for row in self.faults:
                mark = "" if row.ok else "  <-- OUT OF BOUND"
                out.append(f"  {row.fault:28s} | {row.reaction:46s} | {row.bound:22s} | "
                           f"{row.measured}{mark}")
        return out

    @pytest.hookimpl(trylast=True)
    def pytest_terminal_summary(self, terminalreporter: pytest.TerminalReporter) -> None:
        if not self.figures and not self.faults:
            return
        lines = self.lines(terminalreporter.stats)
        terminalreporter.write_sep("=", "HIL summary")
        for line in lines:
            terminalreporter.write_line(line)
        REPORT_PATH.parent.mkdir(parents=True, exist_ok=True)
        REPORT_PATH.write_text("\n".join(lines) + "\n")
        terminalreporter.write_line(f"(written to {REPORT_PATH})")
