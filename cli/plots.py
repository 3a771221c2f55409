"""`minsub-orch plot`: features and return per iteration, seeds as bands, and gamma (the
proposal's Figures 6 and 7); with `--pareto`, the learners against R on each pair of features."""

from __future__ import annotations

from itertools import combinations
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backend_bases import FigureCanvasBase
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator
from sqlalchemy.orm import Session

from orchestrator.artifacts import written
from orchestrator.summaries import (
    IterationStatus,
    RunStatus,
    candidate_features,
    pool_at,
    run_status,
    updated_iterations,
)

REFERENCE_LABEL = "reference pool R"
LEARNER_LABEL = "chosen learner (t = iteration)"
BEATS_R_LABEL = "beats every member of R on both"
COST_AXIS = "normalised cost (lower is better)"
PARETO_COLUMNS = 3
"""Panels per row of `--pareto` (F = 3: one row; 4 features: two rows of three)."""


def figure_format(path: Path) -> str:
    """The image format `path`'s suffix names (`png` for `.png`); `ValueError` naming the
    formats matplotlib writes when it names none of them."""
    formats = FigureCanvasBase.get_supported_filetypes()
    suffix = path.suffix.lower().removeprefix(".")
    if suffix not in formats:
        named = f"suffix {path.suffix!r}" if path.suffix else "no suffix"
        raise ValueError(
            f"{path} has {named}: the figure is written as one of "
            + ", ".join(f".{ext}" for ext in sorted(formats))
        )
    return suffix


def save_figure(fig: Figure, path: Path) -> None:
    """Write `fig` to `path` in the format of its suffix (`figure_format`), whole or not at
    all, and free it."""
    try:
        fmt = figure_format(path)  # from the path: the temporary file's suffix is not its own
        with written(path) as tmp:
            fig.savefig(tmp, dpi=110, format=fmt)
    finally:
        plt.close(fig)


def stored_run_figure(session: Session, run_id: int) -> Figure:
    """`run_figure` of the stored run `run_id`, against the reference pool it ended with."""
    return run_figure(
        run_status(session, run_id),
        candidate_features(session, run_id),
        reference=pool_at(session, run_id, -1),
    )


def run_figure(
    status: RunStatus,
    candidates: list[dict[str, Any]],
    *,
    reference: list[dict[str, Any]] | None = None,
) -> Figure:
    """One panel per feature, one for the env return, one per extra evaluation env (its return),
    one for gamma; x = iteration.

    The line is the chosen learner; the band spans all of the iteration's candidates (seeds);
    dotted grey lines are the reference pool R (`reference`: `summaries.pool_at(..., -1)` rows),
    the novices gamma counts the learner against. Features are in normalised cost units (lower
    is better). Everything is on the selection episodes except the red lines (the chosen
    learner's gamma and return on the held-out report episodes, ALGORITHM.md section 7.1) and
    R's lines on an extra env (on their report episodes, where stored: `status`'s `extra_envs`).
    """
    features: list[str] = status["features"]
    extra_envs: list[str] = status.get("extra_eval_envs", [])
    done = updated_iterations(status)
    if not done:
        raise ValueError(f"run {status['id']} has no finished iteration to plot yet")
    xs = np.array([it["index"] for it in done])
    panels = [*features, "return", *extra_envs, "gamma"]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2), squeeze=False)
    for ax, panel in zip(axes[0], panels, strict=True):
        if panel == "gamma":
            _gamma_panel(ax, xs, done)
        elif panel in extra_envs:
            _extra_env_panel(ax, panel, xs, done, status["pool"])
        else:
            _per_iteration_panel(ax, panel, xs, done, candidates, reference or [])
        ax.set_xlabel("iteration")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # no iteration 0.5
        ax.grid(alpha=0.3)
    fig.suptitle(f"run {status['id']} ({status['env_id']})")
    fig.tight_layout()
    return fig


def _gamma_panel(ax: Axes, xs: np.ndarray, done: list[IterationStatus]) -> None:
    ax.plot(xs, _or_nan([it["gamma"] for it in done]), "o-", label="selection episodes")
    ax.plot(xs, _or_nan([it["gamma_exact"] for it in done]), "s--", alpha=0.6, label="sel., exact")
    held_out = [it["report_gamma"] for it in done]
    if any(g is not None for g in held_out):
        ax.plot(xs, _or_nan(held_out), "D-", color="tab:red", label="held-out report")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=7)
    ax.set_title("gamma")


def _per_iteration_panel(
    ax: Axes,
    panel: str,
    xs: np.ndarray,
    done: list[IterationStatus],
    candidates: list[dict[str, Any]],
    reference: list[dict[str, Any]],
) -> None:
    """A feature (`panel`) or the env return: candidates' band, chosen learner, R's lines."""
    per_it: dict[int, list[float]] = {}
    for c in candidates:
        value = c["return"] if panel == "return" else (c["features"] or {}).get(panel)
        if value is not None:
            per_it.setdefault(c["iteration"], []).append(value)
    chosen = _or_nan(
        [
            it["chosen_return"] if panel == "return" else (it["learner_features"] or {}).get(panel)
            for it in done
        ]
    )
    lo = [min(per_it.get(x, [np.nan])) for x in xs]
    hi = [max(per_it.get(x, [np.nan])) for x in xs]
    ax.fill_between(xs, lo, hi, alpha=0.25, label="candidates")
    ax.plot(xs, chosen, "o-", label="chosen learner")
    if panel == "return" and any(it["report_return_mean"] is not None for it in done):
        held_out = _or_nan([it["report_return_mean"] for it in done])
        ax.plot(xs, held_out, "D-", color="tab:red", label="chosen, held-out")
    for i, novice in enumerate(reference):
        value = novice["return"] if panel == "return" else novice["features"][panel]
        ax.axhline(value, color="grey", ls=":", lw=1, label=REFERENCE_LABEL if i == 0 else None)
    ax.legend(fontsize=7)
    ax.set_title(panel if panel == "return" else f"{panel} (cost / s)")


def _extra_env_panel(
    ax: Axes, env_id: str, xs: np.ndarray, done: list[IterationStatus], pool: list[dict[str, Any]]
) -> None:
    """The chosen learner's return on extra env `env_id` (its selection episodes there), R's
    members as dotted lines (their report episodes where stored, named in the legend)."""
    chosen = _or_nan(
        [(it.get("extra_envs") or {}).get(env_id, {}).get("return_mean") for it in done]
    )
    ax.plot(xs, chosen, "o-", label="chosen learner")
    figures = [m["extra_envs"][env_id] for m in pool if m["extra_envs"]]
    figures = [f for f in figures if f["return_mean"] is not None]
    on = {"held-out" if f["purpose"] == "report" else "sel." for f in figures}
    for i, member in enumerate(figures):
        label = f"{REFERENCE_LABEL} ({', '.join(sorted(on))})" if i == 0 else None
        ax.axhline(member["return_mean"], color="grey", ls=":", lw=1, label=label)
    ax.legend(fontsize=7)
    ax.set_title(f"return on {env_id}", fontsize=9)


def _or_nan(values: list[float | None]) -> list[float]:
    return [np.nan if v is None else v for v in values]


def pareto_figure(points: dict[str, Any]) -> Figure:
    """One panel per pair of features in F (`summaries.pareto_points`): R's members and each
    iteration's chosen learner (coloured and labelled by iteration, joined in order; the
    result ringed) as mean normalised costs, lower-left is better.

    The shaded rectangle is where a learner beats every member of R on both features at once:
    below R's lowest cost on each axis, plus gamma's tolerance `tol`. It answers the paper's
    question (is the learner uniformly better than the demonstrators?) by whether the learner's
    point lies in it; a member of R in the learner's upper-right quadrant is one it dominates on
    that pair (gamma needs it on every feature at once).
    """
    features: list[str] = points["features"]
    if len(features) < 2:
        raise ValueError(
            f"--pareto plots pairs of features: run {points['run']} has one ({features[0]})"
        )
    learners = points["learners"]
    if not learners:
        raise ValueError(f"run {points['run']} has no finished iteration to plot yet")
    pairs = list(combinations(features, 2))
    columns = min(len(pairs), PARETO_COLUMNS)
    rows = -(-len(pairs) // columns)
    fig, grid = plt.subplots(rows, columns, figsize=(4.4 * columns, 4.4 * rows), squeeze=False)
    for unused in grid.flat[len(pairs) :]:
        fig.delaxes(unused)
    axes = list(grid.flat[: len(pairs)])
    on = "held-out report" if points["episodes"] == "report" else "selection"
    iterations = np.array([p["iteration"] for p in learners])
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.9, len(learners)))
    for ax, pair in zip(axes, pairs, strict=True):
        _pareto_panel(ax, pair, points, iterations, colours)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(
        f"run {points['run']} ({points['env_id']}): each iteration's learner against R, "
        f"mean over {points['episode_count']} {on} episodes (the same seeds for all)"
    )
    fig.tight_layout(rect=(0.0, 0.07 / rows, 1.0, 1.0))
    return fig


def _pareto_panel(
    ax: Axes,
    pair: tuple[str, str],
    points: dict[str, Any],
    iterations: np.ndarray,
    colours: np.ndarray,
) -> None:
    """One pair of features of `pareto_figure`."""
    learners, reference = points["learners"], points["reference"]
    ours = np.array([[p["features"][f] for f in pair] for p in learners])
    theirs = np.array([[m["features"][f] for f in pair] for m in reference])
    low, high = np.vstack([ours, theirs]).min(axis=0), np.vstack([ours, theirs]).max(axis=0)
    pad = 0.1 * np.where(high > low, high - low, 1.0)
    start = low - pad
    corner = theirs.min(axis=0) + points["tol"]
    ax.add_patch(
        Rectangle(
            tuple(start),
            *(corner - start),
            color="tab:green",
            alpha=0.15,
            lw=0,
            zorder=0,
            label=BEATS_R_LABEL,
        )
    )
    ax.scatter(
        theirs[:, 0], theirs[:, 1], marker="s", color="black", zorder=3, label=REFERENCE_LABEL
    )
    for member, (x, y) in zip(reference, theirs, strict=True):
        name = member["name"] or f"member {member['rank']}"
        ax.annotate(name, (x, y), xytext=(4, -9), textcoords="offset points", fontsize=7)
    ax.plot(ours[:, 0], ours[:, 1], "-", color="grey", lw=0.8, zorder=1)
    ax.scatter(ours[:, 0], ours[:, 1], c=colours, zorder=4, label=LEARNER_LABEL)
    for t, (x, y) in zip(iterations, ours, strict=True):
        ax.annotate(f"t={t}", (x, y), xytext=(4, 4), textcoords="offset points", fontsize=7)
    best = [i for i, p in enumerate(learners) if p["model"] == points["best_model"]]
    if best:
        ring: dict[str, Any] = {
            "s": 180,
            "facecolors": "none",
            "edgecolors": "tab:red",
            "zorder": 5,
        }
        ax.scatter(ours[best, 0], ours[best, 1], **ring, label="result (best so far)")
    ax.set_xlim(start[0], high[0] + pad[0])
    ax.set_ylim(start[1], high[1] + pad[1])
    ax.set_xlabel(f"{pair[0]}: {COST_AXIS}")
    ax.set_ylabel(f"{pair[1]}: {COST_AXIS}")
    ax.set_title(f"{pair[0]} against {pair[1]}", fontsize=10)
    ax.grid(alpha=0.3)
