"""Rendering for people: rich progress bars while a run is driven, tables after."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict
from typing import Any

from rich import box
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from db.states import RunState
from orchestrator.progress import IterationSummary

console = Console(log_path=False)
errors = Console(stderr=True, log_path=False)


def fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def table_box(out: Console) -> box.Box:
    """The lines of a rich table printed on `out`: rich's own on a terminal, ASCII in a file or
    a pipe (`launch > run.txt`), where box-drawing characters are noise to grep and garbled in a
    viewer that is not UTF-8."""
    return box.HEAVY_HEAD if out.is_terminal else box.ASCII


def per_feature_table(
    title: str,
    rows: Mapping[str, Mapping[str, Any]],
    features: Iterable[str],
    *,
    out: Console = console,
) -> Table:
    """One row per quantity (w, alpha, ...), one column per feature, to be printed on `out`."""
    names = list(features)
    table = Table(title=title or None, title_justify="left", box=table_box(out))
    table.add_column("")
    for name in names:
        table.add_column(name, justify="right")
    for label, values in rows.items():
        table.add_row(label, *(fmt(values.get(name, "")) for name in names))
    return table


class StepsPerSecond(TextColumn):
    """Timesteps per second of a training bar, from its completed count and elapsed time."""

    def __init__(self) -> None:
        super().__init__("")

    def render(self, task: Any) -> Any:
        from rich.text import Text

        if task.total is None or task.fields.get("kind") != "job" or not task.elapsed:
            return Text("")
        return Text(f"{task.completed / task.elapsed:,.0f} steps/s", style="cyan")


class RichProgress:
    """Progress bars: one per running job (timesteps, steps/s, ETA) and one for the run."""

    def __init__(self, *, iterations: int, out: Console | None = None) -> None:
        self.console = out or console
        # In a file (`launch > run.txt`) the bars are drawn once, at the end: no bar of
        # box-drawing characters there, the counts and times are what tells.
        bar = [BarColumn()] if self.console.is_terminal else []
        self.progress = Progress(
            TextColumn("{task.description}"),
            *bar,
            MofNCompleteColumn(),
            StepsPerSecond(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=self.console,
            transient=False,
        )
        self.run_task = self.progress.add_task(
            "run: pool initialisation", total=iterations, kind="run"
        )
        self.jobs: dict[int, TaskID] = {}

    def __enter__(self) -> RichProgress:
        self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()

    def started(self, past: Sequence[IterationSummary]) -> None:
        self.progress.update(self.run_task, completed=len(past))

    def stage(self, text: str, *, jobs: int) -> None:
        self.progress.update(self.run_task, description=f"run: {text}")
        self.console.log(f"{text}: {jobs} job(s) to run")

    def job_progress(self, key: int, label: str, done: int, total: int) -> None:
        if key not in self.jobs:
            self.jobs[key] = self.progress.add_task(label, total=total, kind="job")
        self.progress.update(self.jobs[key], completed=done, total=total)

    def job_finished(self, key: int, label: str, *, ok: bool, message: str = "") -> None:
        task = self.jobs.pop(key, None)
        if task is not None:
            self.progress.remove_task(task)
        if ok:
            self.console.log(f"[green]done[/] {label}")
        else:
            self.console.log(f"[red]failed[/] {label}: {message}")

    def iteration(self, summary: IterationSummary) -> None:
        self.progress.update(self.run_task, completed=summary.index + 1)
        rows: dict[str, Mapping[str, Any]] = {
            "w_t": summary.weights,
            "alpha_t": summary.alphas,
            "|SV_k|": summary.support_counts,
            "gamma_k": summary.gamma_per_feature,
            "w_t+1": summary.weights_next,
        }
        self.console.print(
            f"[bold]iteration {summary.index}[/] ({summary.index + 1} of {summary.iterations}): "
            f"gamma = {summary.gamma:.3f}, return of the chosen learner = "
            f"{summary.chosen_return:.1f} (on the selection episodes; the held-out report "
            "follows when its evaluation is done)"
        )
        self.console.print(per_feature_table("", rows, summary.weights, out=self.console))

    def reported(self, summary: IterationSummary) -> None:
        # Here, not at the top: every command imports this module, most need no ORM.
        from orchestrator.summaries import report_text

        self.console.log(report_text(summary.index, asdict(summary)))

    def finished(self, state: RunState, result: Mapping[str, Any] | None) -> None:
        pass  # the command prints the run's summary and result once `drive` returns

    def log(self, text: str) -> None:
        self.console.log(text)
