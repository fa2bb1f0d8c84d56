"""The console rule that the demo's log is held to (issue 40), as the tests apply it.

A non-blank line is a *library's* when, with Ray's prefix ``(Name[ pid=N][, ip=A][ +time])``
removed, it
- comes from one of Ray's own processes (:data:`RAY_PROCESSES`: Ray Train's controller, the
  raylet, the autoscaler), or from a Ray Train worker without a ``[tag]`` (dasp's lines there
  all start with one, ``[dasp] step 10/300 ...``);
- is a log record: a timestamped header (Python logging's ``2026-12-24 18:45:34,948 INFO``,
  MLflow's ``2026/12/24 18:45:11 INFO``, Ray's C++ ``[2026-12-24 18:45:28,634 I 3606 3606]``,
  glog's ``W1222 15:27:50.095000``);
- is a Python warning (``SomethingWarning:``) or a traceback line;
- is a progress bar (``NN%|``).

Every other line is the project's own. The rule: at least :data:`MIN_OWN_SHARE` of the
non-blank lines are the project's own, no line is longer than :data:`MAX_LINE`, and there is
no ANSI escape and no carriage return.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

MIN_OWN_SHARE = 0.8
MAX_LINE = 300
RAY_PROCESSES = ("TrainController", "raylet", "autoscaler", "monitor", "gcs_server", "dashboard")

ANSI = re.compile(r"\x1b\[[0-9;]*m")
RAY_PREFIX = re.compile(r"^\((?P<name>[\w.()]+)(?: pid=\d+)?(?:, ip=[\d.]+)?(?: \+\S+)?\) ")
LIBRARY = [re.compile(p) for p in (
    r"^\d{4}[-/]\d\d[-/]\d\d[ T]\d\d:\d\d:\d\d",  # Python logging, MLflow
    r"^\[\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d+ [DIWEF] ",  # Ray's C++ log lines
    r"^[DIWEF]\d{4} \d\d:\d\d:\d\d",  # glog (torch's C++)
    r"\b\w*Warning: ",
    r"^Traceback \(most recent call last\)|^\s+File \"",
    r"\d+%\|",
)]


@dataclass
class ConsoleReport:
    own: int = 0
    library: list[str] = field(default_factory=list)
    long: list[str] = field(default_factory=list)
    ansi: int = 0
    carriage_returns: int = 0

    @property
    def total(self) -> int:
        return self.own + len(self.library)

    @property
    def own_share(self) -> float:
        return self.own / max(self.total, 1)

    def problems(self) -> list[str]:
        out = []
        if self.own_share < MIN_OWN_SHARE:
            out.append(f"{self.own} of {self.total} lines are dasp's ({self.own_share:.0%} < {MIN_OWN_SHARE:.0%}); "
                       f"library lines: {self.library[:12]}")
        if self.long:
            out.append(f"{len(self.long)} lines over {MAX_LINE} characters: {[line[:120] for line in self.long[:3]]}")
        if self.ansi:
            out.append(f"{self.ansi} lines with ANSI escapes")
        if self.carriage_returns:
            out.append(f"{self.carriage_returns} lines with a carriage return (\\r progress)")
        return out


def is_library_line(line: str) -> bool:
    prefix = RAY_PREFIX.match(line)
    if prefix:
        name = prefix["name"]
        line = line[prefix.end():]
        if name.startswith(RAY_PROCESSES) or (name == "RayTrainWorker" and not line.startswith("[")):
            return True
    return any(p.search(line) for p in LIBRARY)


def check_console(text: str) -> ConsoleReport:
    """``text`` as written (read it with ``newline=""``, or decode bytes: universal newlines
    would turn tqdm's \r into line ends)."""
    report = ConsoleReport()
    for line in text.split("\n"):
        if not line.strip():
            continue
        report.ansi += "\x1b[" in line
        report.carriage_returns += "\r" in line
        if len(line) > MAX_LINE:
            report.long.append(line)
        if is_library_line(ANSI.sub("", line.replace("\r", ""))):
            report.library.append(line.strip()[:160])
        else:
            report.own += 1
    return report
