"""Draw docs/img/architecture.png: the packages, one iteration's data flow, numbered, and the
held-out report jobs beside it.

    python docs/make_architecture_figure.py            # writes docs/img/architecture.png
    python docs/make_architecture_figure.py -o x.png

Boxes are packages (bold title) and their modules; solid numbered arrows are the data flow of
docs/ARCHITECTURE.md, section "One iteration"; grey dashed arrows are "uses" (imports) that
carry no data of their own. Only matplotlib is needed (no database, no Ray).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

OUTPUT = Path(__file__).resolve().parent / "img" / "architecture.png"

# Colours per package (fill of the package frame; modules are drawn white inside it).
CLI = "#e8eef7"
ORCH = "#eef6e8"
WORKERS = "#fbeee2"
DB = "#f3e8f6"
CORE = "#f6f3dc"
FLOW = "#1f5fa8"
USES = "#8a8a8a"

Box = tuple[float, float, float, float]  # x, y, width, height (data units)


def frame(ax: Axes, box: Box, title: str, colour: str) -> None:
    """A package: a rounded, filled frame with its name at the top left."""
    x, y, w, h = box
    ax.add_patch(
        FancyBboxPatch(
            (x, y), w, h, boxstyle="round,pad=0.2,rounding_size=0.8", fc=colour, ec="#555555"
        )
    )
    ax.text(x + 0.6, y + h - 0.5, title, ha="left", va="top", fontsize=13, fontweight="bold")


def module(ax: Axes, box: Box, title: str, body: str, colour: str = "white") -> None:
    """A module inside a package: its file name in bold, then what it does."""
    x, y, w, h = box
    ax.add_patch(
        FancyBboxPatch(
            (x, y), w, h, boxstyle="round,pad=0.1,rounding_size=0.4", fc=colour, ec="#777777"
        )
    )
    ax.text(x + w / 2, y + h - 0.5, title, ha="center", va="top", fontsize=11, fontweight="bold")
    ax.text(x + w / 2, y + h - 2.3, body, ha="center", va="top", fontsize=9.5, linespacing=1.3)


def arrow(
    ax: Axes,
    start: tuple[float, float],
    end: tuple[float, float],
    *,
    step: int | None = None,
    label: str = "",
    label_at: float = 0.5,
    label_offset: tuple[float, float] = (0.0, 0.0),
    curve: float = 0.0,
    uses: bool = False,
) -> None:
    """A data-flow arrow (numbered `step`, with `label` beside the number), or a "uses" one."""
    ax.add_patch(
        FancyArrowPatch(
            start,
            end,
            arrowstyle="-|>",
            mutation_scale=14,
            lw=1.0 if uses else 1.8,
            ls=(0, (4, 3)) if uses else "-",
            color=USES if uses else FLOW,
            connectionstyle=f"arc3,rad={curve}",
            shrinkA=2,
            shrinkB=2,
            zorder=3,
        )
    )
    if step is None and not label:
        return
    mx = start[0] + (end[0] - start[0]) * label_at + label_offset[0]
    my = start[1] + (end[1] - start[1]) * label_at + label_offset[1]
    if step is not None:
        ax.text(
            mx,
            my,
            str(step),
            ha="center",
            va="center",
            fontsize=10,
            fontweight="bold",
            color="white",
            bbox={"boxstyle": "circle,pad=0.25", "fc": FLOW, "ec": FLOW},
            zorder=5,
        )
    if label:
        ax.text(
            mx + 1.3,
            my,
            label,
            ha="left",
            va="center",
            fontsize=8.5,
            color=USES if uses else FLOW,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.9},
            zorder=4,
        )


STEPS = (
    "1  minsub-orch launch (cli.runs.launch): loading.load_config, db.open.open_writable,\n"
    "    coordinator.create_run (the runs row, the novices' jobs), then Coordinator.drive:\n"
    "    repository.acquire_lock, reopen what a stop left open, the next stage (its open\n"
    "    jobs, the run's open report jobs)",
    "2  JobRunner.run(job_ids, background=reports): at most workers in flight; reports\n"
    "    take the free workers and may run on into the next stage",
    "3  per job (a TrackedJob, its JobSpec read once): OutcomeWriter.reuse an equal\n"
    "    job (JobSpec.key), or RayDispatcher.submit (the parent, or the model a report\n"
    "    evaluates: share)",
    "4  a Ray task: dispatcher.execute_job calls workers.training.run_job (train and\n"
    "    evaluate on selection seeds; a report only evaluates, on report seeds)",
    "5  a TaskOutcome (JobResult, or the error and its traceback) comes back from wait",
    "6  OutcomeWriter.store, one transaction: artifact, jobs, models, episodes rows\n"
    "    (a report: episodes with purpose = report for the model it evaluated, no model)",
    "7  all settled: the coordinator's update calls recording.read_update_inputs\n"
    "    (stored rows, FeatureStore's normalised selection features: UpdateInputs)",
    "8  decisions.plan_update (pure; minsub_core.minsub_update inside) returns an UpdatePlan",
    "9  recording.record_reports (report_* of earlier iterations, via results.compare), then\n"
    "    record_update: iterations, support_sets, pool_events, runs (same transaction)",
    "10 record_update: schedule_iteration (t + 1's row and jobs, new_jobs), the report job\n"
    "    of t's chosen learner (new_report_jobs; after the last t, the result's too); back to 2",
    "11 after the last iteration: the held-out reports stage (JobRunner.run on the open\n"
    "    reports), then recording.record_result (runs.result, done; failed if a report failed)",
)


LAYOUT: list[tuple[str, tuple[Any, ...]]] = [
    (
        "frame",
        (
            (2, 56, 96, 8.5),
            "cli/",
            CLI,
        ),
    ),
    (
        "module",
        (
            (14, 57, 34, 5.2),
            "runs.py",
            "launch, resume, sweep: parse, open the db,\n"
            "create_run, RayDispatcher, Coordinator.drive",
        ),
    ),
    (
        "module",
        (
            (51, 57, 45, 5.2),
            "reading.py · models.py · admin.py · console.py",
            "status, pool, sql, plot (read-only); train, render; config, db upgrade;\n"
            "RichProgress (a progress.Observer)",
        ),
    ),
    (
        "frame",
        (
            (2, 20, 96, 33.5),
            "orchestrator/",
            ORCH,
        ),
    ),
    (
        "module",
        (
            (4, 42, 15, 8),
            "config.py · cluster.py",
            "ExperimentConfig, to_params()\nloading.py: load_config\ncheck_address (no Ray)",
        ),
    ),
    (
        "module",
        (
            (22, 42, 24, 8),
            "coordinator.py",
            "create_run · Coordinator.drive:\nlock and heartbeat, resume;\n"
            "stages: the pool, each\niteration, held-out reports",
        ),
    ),
    (
        "module",
        (
            (49, 42, 15, 8),
            "features.py",
            "FeatureStore: stored\nepisodes to normalised\nfeatures (selection;\nreport apart)",
        ),
    ),
    (
        "module",
        (
            (67, 42, 13, 8),
            "held_out.py",
            "held-out reports:\ncompare, bootstrap,\nWilson, the result\n(read by no decision)",
        ),
    ),
    (
        "module",
        (
            (83, 42, 13, 8),
            "progress.py ·\nsummaries.py",
            "\nObserver protocol,\nrun.log; read-side\nsummaries (status)",
        ),
    ),
    (
        "module",
        (
            (4, 22, 15, 15),
            "dispatcher.py",
            "the Ray edge:\nRayDispatcher\nsubmit · wait · share\nexecute_job\n\n"
            "sweep.py: Ray Tune,\none trial = one run\n(the only other\nmodule importing Ray)",
        ),
    ),
    (
        "module",
        (
            (22, 22, 20, 15),
            "jobs.py",
            "JobRunner.run: schedules;\noutcomes.py writes: reuse,\nstart, store (db.lifecycle)\n\n"
            "new_jobs (trainings),\nnew_report_jobs\n(JobSpec to_json, key)\n\nDispatcher protocol",
        ),
    ),
    (
        "module",
        (
            (47, 22, 22, 15),
            "recording.py",
            "read_update_inputs\n(stored rows in)\n\n"
            "record_pool · record_update\nschedule_iteration\n"
            "record_reports · record_result\n(rows out, in the caller's\ntransaction)",
        ),
    ),
    (
        "module",
        (
            (74, 22, 22, 15),
            "decisions.py",
            "pure functions,\nno database, no Ray:\n\nplan_pool -> PoolPlan\nplan_update(inputs)\n"
            "  -> UpdatePlan\n(choice, update, pool,\nbest, stop, next)",
        ),
    ),
    (
        "frame",
        (
            (2, -1, 30, 17.5),
            "workers/  (inside a Ray task)",
            WORKERS,
        ),
    ),
    (
        "module",
        (
            (4, 0, 26, 12.5),
            "training.py · specs.py",
            "run_job(JobSpec) -> JobResult:\ntrain (SB3 PPO / TD3 / SAC under\nthe weights), "
            "evaluate on the\nselection seeds; evaluation-only\n(train = None): a report on\n"
            "report seeds; TaskOutcome\nenvs/, models.py (bytes, hash)",
        ),
    ),
    (
        "frame",
        (
            (35, -1, 39, 17.5),
            "db/",
            DB,
        ),
    ),
    (
        "module",
        (
            (37, 0, 17, 12.5),
            "lifecycle · repository",
            "lifecycle.py: every\nstate change, legal\ntransitions as data;\n"
            "the other queries and\nwrites; EpisodeTable",
        ),
    ),
    (
        "module",
        (
            (56, 0, 16, 12.5),
            "models · states",
            "typed ORM, StrEnums\n(JobKind.REPORT,\nEpisodePurpose);\nengine.py, open.py,\n"
            "schema.py + migr-\nations/ (Alembic),\nviews",
        ),
    ),
    (
        "frame",
        (
            (77, -1, 21, 17.5),
            "minsub_core/",
            CORE,
        ),
    ),
    (
        "module",
        (
            (79, 0, 17, 12.5),
            "numpy only",
            "feature_scales\nchoose_learner\nminsub_update\ndemonstrator_to_\nremove, metrics",
        ),
    ),
]
"""The boxes, in drawing order: a `frame` (a package) or a `module` (one of its modules),
with the arguments each takes after the axes."""


def draw(output: Path) -> None:
    fig, ax = plt.subplots(figsize=(17, 12.0))
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1)
    ax.set_xlim(0, 100)
    ax.set_ylim(-19, 66)
    ax.set_axis_off()

    # --- packages and modules, top (imports) to bottom (imported) --------------------------
    for kind, args in LAYOUT:
        (frame if kind == "frame" else module)(ax, *args)

    # --- the data flow of one iteration -----------------------------------------------------
    arrow(ax, (31, 57), (34, 50.2), step=1, label="create_run, drive", label_at=0.62)
    arrow(ax, (30, 42), (31, 37.2), step=2, label="JobRunner.run", label_at=0.5)
    arrow(ax, (22, 31), (19, 31), step=3, label_at=0.5, label_offset=(0, 1.6))
    arrow(ax, (8.5, 22), (8.5, 12.7), step=4, label="Ray task", label_at=0.45)
    arrow(ax, (15, 12.7), (15, 22), step=5, label="TaskOutcome", label_at=0.55)
    arrow(ax, (36, 22), (42, 12.7), step=6, label="store", label_at=0.5)
    arrow(ax, (45.5, 12.7), (51, 22), step=7, label="read", label_at=0.55)
    arrow(ax, (69, 31.5), (74, 31.5), step=8, label_at=0.5, label_offset=(0, 1.6))
    arrow(ax, (74, 27.5), (69, 27.5), label_at=0.5)
    arrow(ax, (60, 22), (56, 12.7), step=9, label="record", label_at=0.45)
    arrow(
        ax,
        (60, 37.2),
        (44, 42),
        step=10,
        label="next stage",
        label_at=0.45,
        label_offset=(0, 0.8),
        curve=0.25,
    )
    arrow(
        ax,
        (38, 42),
        (49, 37.2),
        step=11,
        label="the result",
        label_at=0.5,
        label_offset=(-1.4, -0.2),
    )
    # --- "uses" that carry no data of their own ---------------------------------------------
    arrow(ax, (88, 22), (88, 12.7), uses=True, label="uses", label_at=0.5)
    arrow(ax, (56.5, 42), (56.5, 37.2), uses=True)
    arrow(ax, (70, 42), (66, 37.2), uses=True)

    # --- the numbered steps and the import rule ---------------------------------------------
    ax.text(
        2,
        -3.5,
        "One iteration (docs/ARCHITECTURE.md):",
        ha="left",
        va="top",
        fontsize=11,
        fontweight="bold",
        color=FLOW,
    )
    left, right = STEPS[:6], STEPS[6:]
    for column, steps in ((2, left), (51, right)):
        ax.text(
            column,
            -6.0,
            "\n".join(steps),
            ha="left",
            va="top",
            fontsize=10.5,
            linespacing=1.4,
        )
    ax.text(
        98,
        -3.5,
        "Imports point down: cli -> orchestrator, db, workers; orchestrator -> workers, db, "
        "minsub_core; workers, db and minsub_core import none of the others",
        ha="right",
        va="top",
        fontsize=9,
        color="#444444",
        style="italic",
    )

    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=130, bbox_inches="tight")
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, default=OUTPUT)
    args = parser.parse_args()
    draw(args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
