"""Carry the artifacts an unfinished run needs from one machine's storage to the next's.

A run resumes from its database, and the database travels (a copy, or `minsub-orch db export`);
its models' artifacts live in the storage folder, which a session's machine here does not keep.
What a resume cannot do without is small: the models that a job not yet done starts from or
evaluates (`spec.parent_model_id`: the next candidate's parent, the models whose reports are
still to run). Without them the resume trains their chains again (`OutcomeWriter.load`), which
for the plain TD3 chain is half an hour of one core per model. `save` copies just those,
each checked against its hash, into a folder that can be committed; `restore` puts them, checked
again, into the run's folder of the storage the resume is given, where the resume finds them by
their hash (a storage folder at another path than the database's records is looked up so).

    python -m results.carry save --db DB --run N --to results/carry
    python -m results.carry restore --run N --from results/carry --storage STORAGE

`save` removes from `--to` the run's artifacts that are no longer needed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from db.engine import make_engine, session_scope
from db.models import Job, Model
from db.states import JobState
from orchestrator.artifacts import (
    ArtifactDamagedError,
    content_path,
    read_artifact,
    run_folder,
    write_artifact,
)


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
    target = run_folder(folder, run_id)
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


def restore(run_id: int, folder: Path, storage: Path) -> list[Path]:
    """Put run `run_id`'s artifacts carried in `folder` into the run's folder of `storage`
    (the `--storage` of the resume), each checked against the hash its name says; the resume
    finds them there by hash (`OutcomeWriter.load`). One there already is kept. Returns the
    paths written."""
    out, target = [], run_folder(storage, run_id)
    for carried in sorted((run_folder(folder, run_id) / "models").glob("*.zip")):
        digest = carried.stem
        if not content_path(target, digest).exists():
            out.append(write_artifact(target, read_artifact(carried, digest), digest))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=["save", "restore"])
    parser.add_argument("--db", type=Path, help="the run's SQLite database (save)")
    parser.add_argument("--storage", type=Path, help="the resume's storage folder (restore)")
    parser.add_argument("--run", type=int, required=True)
    parser.add_argument("--to", "--from", dest="folder", type=Path, required=True)
    args = parser.parse_args()
    if args.action == "restore":
        if args.storage is None:
            parser.error("restore needs --storage")
        paths = restore(args.run, args.folder, args.storage)
    else:
        if args.db is None:
            parser.error("save needs --db")
        paths, left_out = save(f"sqlite:///{args.db}", args.run, args.folder)
        for reason in left_out:
            print(f"not carried: {reason}", file=sys.stderr)
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
