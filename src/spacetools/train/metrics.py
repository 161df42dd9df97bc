"""Training logs: one CSV row per logged step (plus TensorBoard scalars when installed) and a curves PNG.

The CSV is rewritten atomically on every append (small files: hundreds of rows), so a killed run never leaves a
torn row; on resume, rows past the checkpoint's step are dropped so the log ends as an uninterrupted run's would.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from spacetools.io import write_text_atomic

__all__ = ["TrainingLog", "plot_curves", "read_log"]

logger = logging.getLogger(__name__)


def read_log(path: str | os.PathLike) -> list[dict]:
    """Rows of a log CSV with numbers parsed (empty cells are dropped)."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    with open(path, newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            parsed = {}
            for key, value in row.items():
                if value in ("", None):
                    continue
                try:
                    parsed[key] = float(value)
                except ValueError:
                    parsed[key] = value
            rows.append(parsed)
    return rows


class TrainingLog:
    """``log.csv`` (and ``tensorboard/``) of one run; ``append(row)`` with a ``step`` key."""

    def __init__(self, directory: str | os.PathLike, tensorboard: bool = True, enabled: bool = True):
        self.directory = Path(directory)
        self.path = self.directory / "log.csv"
        self.enabled = enabled
        self.rows: list[dict] = read_log(self.path) if enabled else []
        self._writer = None
        if enabled and tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._writer = SummaryWriter(str(self.directory / "tensorboard"))
            except Exception as error:  # noqa: BLE001 (tensorboard not installed: CSV only)
                logger.info("TensorBoard logging off (%s)", error)

    def truncate(self, step: int) -> None:
        """Drop rows after ``step`` (resume from a checkpoint taken at ``step``)."""
        kept = [row for row in self.rows if row.get("step", 0) <= step]
        if len(kept) != len(self.rows):
            self.rows = kept
            self._write()
            if self._writer is not None:  # TensorBoard hides the dead run's later steps too
                from torch.utils.tensorboard import SummaryWriter

                self._writer.close()
                self._writer = SummaryWriter(str(self.directory / "tensorboard"), purge_step=step + 1)

    def resume(self, step: int, saved_rows: list[dict] | None = None) -> None:
        """Resume at a checkpoint taken at ``step``: rows after it are dropped, and the checkpoint's own copy of
        the rows (``saved_rows``) replaces the CSV's, which a workflow manager may have deleted with a killed job's
        outputs."""
        self.truncate(step)
        if saved_rows:
            self.rows = [dict(row) for row in saved_rows if row.get("step", 0) <= step]
            self._write()

    def append(self, row: dict) -> None:
        if not self.enabled:
            return
        self.rows.append(dict(row))
        self._write()
        if self._writer is not None:
            for key, value in row.items():
                if key != "step" and isinstance(value, (int, float)) and math.isfinite(value):
                    self._writer.add_scalar(key, value, int(row.get("step", 0)))
            self._writer.flush()

    def _write(self) -> None:
        columns: list[str] = []
        for row in self.rows:
            columns += [key for key in row if key not in columns]
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=columns)
        writer.writeheader()
        for row in self.rows:
            writer.writerow({key: _cell(row.get(key)) for key in columns})
        self.directory.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.path, buffer.getvalue())

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


def _cell(value: Any) -> Any:
    if isinstance(value, float):
        return f"{value:.6g}"
    return "" if value is None else value


#: Panels of the curves figure: (title, columns); absent columns are skipped.
PANELS: Sequence[tuple[str, Sequence[str]]] = (
    ("reward", ("reward_mean", "accuracy_mean", "probe_reward", "probe_accuracy")),
    ("loss", ("loss",)),
    ("KL to reference", ("kl",)),
    ("entropy", ("entropy",)),
    ("response tokens / rollout", ("response_tokens",)),
    ("tool calls / rollout", ("tool_calls",)),
    ("tool error rate", ("tool_error_rate",)),
    ("degenerate groups", ("degenerate_rate",)),
    ("learning rate", ("learning_rate",)),
)


def plot_curves(log: str | os.PathLike | list[dict], out: str | os.PathLike, title: str = "") -> Path | None:
    """A grid of training curves (one panel per logged quantity) as PNG; None when the log is empty."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(log) if not isinstance(log, list) else log
    if not rows:
        return None
    panels = [(name, [c for c in columns if any(c in r for r in rows)]) for name, columns in PANELS]
    panels = [(name, columns) for name, columns in panels if columns]
    columns_count = 3
    lines = max(1, math.ceil(len(panels) / columns_count))
    figure, axes = plt.subplots(lines, columns_count, figsize=(4.2 * columns_count, 2.8 * lines), squeeze=False)
    for axis in axes.flat:
        axis.set_visible(False)
    for axis, (name, columns) in zip(axes.flat, panels):
        axis.set_visible(True)
        for column in columns:
            points = [(r["step"], r[column]) for r in rows if column in r and isinstance(r[column], float)]
            if points:
                xs, ys = zip(*points)
                axis.plot(xs, ys, marker="." if len(xs) < 40 else None, label=column)
                if len(ys) >= 8 and column.endswith("_mean"):  # a moving average shows the trend under the noise
                    window = max(3, len(ys) // 8)
                    smooth = [sum(ys[max(0, i - window + 1):i + 1]) / len(ys[max(0, i - window + 1):i + 1])
                              for i in range(len(ys))]
                    axis.plot(xs, smooth, linewidth=2, alpha=0.7, label=f"{column} (avg {window})")
        axis.set_title(name, fontsize=10)
        axis.set_xlabel("step", fontsize=8)
        axis.grid(alpha=0.3)
        if len(columns) > 1 or any(c.endswith(("_mean", "_reward")) for c in columns):
            axis.legend(fontsize=7)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    from spacetools.io import atomic_path

    with atomic_path(out) as temporary:
        temporary.write_bytes(buffer.getvalue())
    return out
