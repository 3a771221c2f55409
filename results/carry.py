"""Carry the artifacts an unfinished run needs from one machine's storage to the next's.

A run resumes from its database, and the database travels (a copy, or `minsub-orch db export`);
its models' artifacts live in the storage folder, which a session's machine here does not keep.
What a resume cannot do without is small: the models that a job not yet done starts from or
evaluates (`spec.parent_model_id`: the next candidate's parent, the models whose reports are
still to run). Without them the resume trains their chains again (`OutcomeWriter.load`), which
for the plain TD3 chain is half an hour of one core per model. `save` copies just those,
each checked against its hash, into a folder that can be committed; `restore` puts them back
where the database says they live, checked again.

    python -m results.carry save --db DB --run N --to results/carry
    python -m results.carry restore --db DB --run N --from results/carry

`save` removes from `--to` the run's artifacts that are no longer needed.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from db.engine import make_engine, session_scope
from db.models import Job, Model
from db.states import JobState
from orchestrator.artifacts import ArtifactDamagedError, read_artifact, write_artifact


def needed_models(session: Session, run_id: int) -> dict[str, Path]:
    """The artifacts that run `run_id`'s jobs not yet done start from or evaluate: artifact
    hash -> the path the database stores for it."""
    parents = session.scalars(
        select(Job.spec["parent_model_id"].as_integer()).where(
            Job.run_id == run_id, Job.state != JobState.DONE
        )
    )
    ids = {model_id for model_id in parents if model_id is not None}
    models = session.scalars(select(Model).where(Model.id.in_(ids))).all()
    return {model.artifact_hash: Path(model.artifact_path) for model in models}


def save(url: str, run_id: int, folder: Path) -> tuple[list[Path], list[str]]:
    """Copy the run's needed artifacts into `folder/run-<id>/models/`, each checked against its
    hash, and remove the ones there that are needed no longer. Returns the paths written and
    why each needed artifact that is not was left out (missing or damaged here: the resume
    trains it again)."""
    with session_scope(make_engine(url)) as session:
        needed = needed_models(session, run_id)
    target = folder / f"run-{run_id}"
    written, left_out = [], []
    for digest, path in needed.items():
        try:
            data = read_artifact(path, digest)
        except ArtifactDamagedError as err:
            left_out.append(str(err))
            continue
        written.append(write_artifact(target, data, digest))
    for stale in (target / "models").glob("*.zip"):
        if stale.stem not in needed:
            stale.unlink()
    return written, left_out


def restore(url: str, run_id: int, folder: Path) -> list[Path]:
    """Put the run's carried artifacts in `folder/run-<id>/models/` back at the paths the
    database stores, each checked against its hash; a needed one missing from `folder` is left
    to the resume, which trains it again. Returns the paths restored."""
    with session_scope(make_engine(url)) as session:
        needed = needed_models(session, run_id)
    out = []
    for digest, path in needed.items():
        carried = folder / f"run-{run_id}" / "models" / f"{digest}.zip"
        if not carried.exists() or path.exists():
            continue
        read_artifact(carried, digest)
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(carried, path)
        out.append(path)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=["save", "restore"])
    parser.add_argument("--db", type=Path, required=True, help="the run's SQLite database")
    parser.add_argument("--run", type=int, required=True)
    parser.add_argument("--to", "--from", dest="folder", type=Path, required=True)
    args = parser.parse_args()
    url = f"sqlite:///{args.db}"
    if args.action == "restore":
        paths = restore(url, args.run, args.folder)
    else:
        paths, left_out = save(url, args.run, args.folder)
        for reason in left_out:
            print(f"not carried: {reason}", file=sys.stderr)
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
