"""Commands on single models outside any run: `train`, `render` and `export`."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from cli.common import DbOption, StorageOption, fail, user_errors, write_errors
from cli.console import console, per_feature_table


def train(
    weights: Annotated[
        str, typer.Option("--weights", help="Reward weights, e.g. torque=-1,fall=0 (others 1).")
    ] = "",
    algo: Annotated[str, typer.Option("--algo", help="ppo | td3 | sac")] = "ppo",
    env_id: Annotated[
        str, typer.Option("--env", help="A gymnasium env with a components adapter.")
    ] = "BipedalWalker-v3",
    timesteps: Annotated[int, typer.Option("--timesteps", min=1)] = 300_000,
    seed: Annotated[int, typer.Option("--seed", min=0)] = 0,
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="Evaluation episodes.")] = 10,
    hyperparams: Annotated[
        str, typer.Option("--hyperparams", help="Overrides as JSON, e.g. '{\"n_envs\": 8}'.")
    ] = "{}",
    db: DbOption = None,
    storage: StorageOption = None,
) -> None:
    """One training under given weights (the proposal's reward-function figures), stored as a
    model that `render` can show."""
    from db.open import open_writable
    from orchestrator.artifacts import storage_root
    from orchestrator.standalone import train_and_store
    from workers.training import TrainSpec

    with user_errors(), write_errors():
        try:
            pairs = (p.split("=", 1) for p in weights.split(",") if p.strip())
            parsed = {k.strip(): float(v) for k, v in pairs}
        except ValueError:
            fail(f"--weights expects name=number pairs separated by commas, got {weights!r}")
        try:
            overrides = json.loads(hyperparams)
        except json.JSONDecodeError as err:
            fail(f"--hyperparams is not JSON: {err}")
        try:
            spec = TrainSpec(
                env_id=env_id,
                weights=parsed,
                seed=seed,
                timesteps=timesteps,
                algo=algo,
                hyperparams=overrides,
            )
        except ValueError as err:
            fail(str(err))
        engine = open_writable(db)
        summary = train_and_store(
            engine,
            spec,
            episodes=episodes,
            storage=storage_root(storage, db=db),
            progress=_bar(timesteps),
        )
    console.print(
        per_feature_table(
            f"model {summary['model']}: mean over {episodes} episodes "
            "(raw costs, lower is better); "
            f"return {summary['return']:.1f}",
            {"cost": summary["costs"]},
            summary["costs"],
        )
    )


def _bar(total: int) -> Callable[[int, int], None]:
    """A transient progress bar of a training's timesteps, as `train_and_store`'s callback."""
    from rich.progress import Progress

    progress = Progress(console=console, transient=True)
    task = progress.add_task("training", total=total)
    progress.start()

    def report(done: int, total_: int) -> None:
        progress.update(task, completed=done, total=total_)
        if done >= total_:
            progress.stop()

    return report


def render(
    model_id: int,
    output: Annotated[
        Path, typer.Option("-o", "--output", help="GIF or MP4 file to write (.gif, .mp4).")
    ],
    seed: Annotated[int, typer.Option("--seed")] = 0,
    max_steps: Annotated[int | None, typer.Option("--max-steps", min=1)] = None,
    video: Annotated[
        str | None,
        typer.Option("--format", help="gif | mp4 [default: from the output's suffix]"),
    ] = None,
    env_id: Annotated[
        str | None,
        typer.Option(
            "--env",
            help="Render on this env instead of the model's own (same observation and action "
            "spaces, e.g. BipedalWalkerHardcore-v3 for a BipedalWalker-v3 model).",
        ),
    ] = None,
    db: DbOption = None,
) -> None:
    """A GIF or MP4 of a stored model's rollout."""
    from db.open import open_existing
    from orchestrator.standalone import render_model

    with user_errors(), write_errors():
        engine = open_existing(db)
        try:
            frames = render_model(
                engine,
                model_id,
                output,
                seed=seed,
                max_steps=max_steps,
                env_id=env_id,
                fmt=video,
            )
        except (LookupError, ValueError) as err:  # ValueError: the format, the env's spaces
            fail(str(err))
    console.print(f"wrote {output} ({frames} frames)")


def export(
    model_id: int,
    output: Annotated[Path, typer.Option("-o", "--output", help="Folder to write into.")],
    layout: Annotated[
        str,
        typer.Option(
            "--format",
            help="zoo: rl-baselines3-zoo's experiment layout (`DIR/<algo>/<env>_1/...`); "
            "sb3: DIR/model.zip and DIR/vecnormalize.pkl",
        ),
    ] = "zoo",
    db: DbOption = None,
) -> None:
    """Write a stored model as the files SB3 and rl-baselines3-zoo read (`workers.export`):
    load `model.zip` with plain `PPO.load`, run the zoo layout with `python -m rl_zoo3.enjoy`.
    vecnormalize.pkl is a pickle, as SB3 saves it: loading it runs code, so load only exports
    you trust."""
    from db.open import open_existing
    from orchestrator.standalone import export_stored_model

    with user_errors(), write_errors():
        engine = open_existing(db)
        try:
            done = export_stored_model(engine, model_id, output, layout)
        except (LookupError, ValueError) as err:  # ValueError: an unknown --format
            fail(str(err))
    console.print(f"wrote model {model_id} to {done.folder}:", highlight=False, soft_wrap=True)
    for path in done.files:
        console.print(f"  {path}", highlight=False, soft_wrap=True)
    if layout == "zoo":
        console.print(
            f"run it: python -m rl_zoo3.enjoy --algo {done.algo} --env {done.env_id} "
            f"-f {output} --exp-id 1 --no-render --gym-packages workers.envs",
            highlight=False,
            soft_wrap=True,
        )


def clone(
    run_id: int,
    output: Annotated[Path, typer.Option("-o", "--output", help="Folder to write into.")],
    episodes: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Selection seeds each member of R is replayed on (default: the most a decision "
            "may read, selection.max_episodes).",
        ),
    ] = None,
    db: DbOption = None,
) -> None:
    """Behaviour cloning of a run's R (`workers.cloning`): the run's learner fitted to the
    actions of every member of R that is a policy, replayed on the run's selection seeds,
    written as `export --format sb3` writes a model: use it as a `kind = "sb3"` demonstrator to
    compare it with R and with MinSub's learners (the imitation baseline). Reads the database
    only."""
    from db.open import open_existing
    from orchestrator.standalone import clone_reference

    with user_errors(), write_errors():
        engine = open_existing(db)
        try:
            done, pairs, members = clone_reference(engine, run_id, output, episodes=episodes)
        except (LookupError, ValueError) as err:
            fail(str(err))
    console.print(
        f"cloned R of run {run_id} (models {', '.join(map(str, members))}) from {pairs} "
        f"observation-action pairs into {done.folder}:",
        highlight=False,
        soft_wrap=True,
    )
    for path in done.files:
        console.print(f"  {path}", highlight=False, soft_wrap=True)
