"""What a batch did: the per-task records, the summary file and the progress bar."""

from __future__ import annotations

import sys
from dataclasses import dataclass

__all__ = ["SUMMARY_NAME", "Summary", "ProgressBar", "record"]

#: The summary written into the output folder.
SUMMARY_NAME = "batch-summary.json"


@dataclass
class Summary:
    """What a batch did.

    Attributes
    ----------
    out_dir : str
    tasks : list of dict
        Per task, in graph order: ``task``, ``kind``, ``character``, ``motion``, ``status``
        (``done``, ``skipped`` or ``failed``), ``error`` (None or the message), ``note``, ``seconds``
        (time spent in the task, 0 when skipped before submission), ``worker``.
    seconds : float
        Wall-clock time of the whole batch.
    scheduler : str
        ``serial``, ``local`` (a LocalCluster started for this batch), or the scheduler address.
    """

    out_dir: str
    tasks: list
    seconds: float
    scheduler: str

    def _with(self, status):
        return [t for t in self.tasks if t["status"] == status]

    @property
    def done(self) -> list:
        return self._with("done")

    @property
    def skipped(self) -> list:
        return self._with("skipped")

    @property
    def failed(self) -> list:
        return self._with("failed")

    @property
    def ok(self) -> bool:
        """True when no task failed."""
        return not self.failed

    def status(self, name: str) -> str:
        """The status of the task called ``name``."""
        for t in self.tasks:
            if t["task"] == name:
                return t["status"]
        raise KeyError(name)

    def to_dict(self) -> dict:
        return {
            "out_dir": self.out_dir,
            "scheduler": self.scheduler,
            "seconds": round(self.seconds, 3),
            "counts": {
                "done": len(self.done),
                "skipped": len(self.skipped),
                "failed": len(self.failed),
                "total": len(self.tasks),
            },
            "failed": [{"task": t["task"], "error": t["error"]} for t in self.failed],
            "tasks": self.tasks,
        }

    def format(self) -> str:
        """A few human-readable lines: the counts, then one line per failed task with its reason."""
        lines = [
            f"batch: {len(self.done)} done, {len(self.skipped)} skipped, {len(self.failed)} failed "
            f"of {len(self.tasks)} tasks in {self.seconds:.1f} s ({self.scheduler})"
        ]
        for t in self.failed:
            lines.append(f"  FAILED {t['task']}: {t['error']}")
        for t in self.tasks:
            if t.get("note") and t["status"] != "failed":
                lines.append(f"  note {t['task']}: {t['note']}")
        return "\n".join(lines)


class ProgressBar:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

    def __init__(self, total: int, enabled=None):
        self.total, self.n, self.failed = total, 0, 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled

    def update(self, result: dict) -> None:
        self.n += 1
        self.failed += result["status"] == "failed"
        if self.enabled:
            width = 30
            fill = int(width * self.n / max(self.total, 1))
            sys.stderr.write(
                f"\rcharanim batch [{'#' * fill}{'.' * (width - fill)}] {self.n}/{self.total} tasks"
                f"{f', {self.failed} failed' if self.failed else ''}  "
            )
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def record(result: dict) -> dict:
    """The part of a task's result that goes into the summary."""
    return {
        k: result[k]
        for k in ("task", "kind", "character", "motion", "status", "error", "note", "seconds", "worker")
    }
