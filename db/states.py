"""The states and kinds stored in the database, as `StrEnum`s.

Each member's value is the string the database has always held (`Run.state == "running"`), so
rows written by any version read back as members and no migration is needed; a misspelt member
is an `AttributeError` at import, where a misspelt string silently never matched.
"""

from __future__ import annotations

from enum import StrEnum


class RunState(StrEnum):
    """`created -> pool_init -> running -> done`, or `failed` / `interrupted` (resumable)."""

    CREATED = "created"
    POOL_INIT = "pool_init"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    INTERRUPTED = "interrupted"

    def is_active(self) -> bool:
        """A coordinator drives it now (or would, had it not been killed)."""
        return self in (RunState.CREATED, RunState.POOL_INIT, RunState.RUNNING)


class JobState(StrEnum):
    """`pending -> running -> done | failed`; a failed attempt with attempts left is `pending`."""

    PENDING = "pending"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"

    def is_open(self) -> bool:
        """Not settled yet: it is (or will be) submitted."""
        return self in (JobState.PENDING, JobState.RUNNING)


class JobKind(StrEnum):
    """What a job is for: each kind either trains a model (`trains`) or evaluates a stored one as
    it is, and its episodes are selection or held-out report episodes (`held_out`)."""

    POOL = "pool_init"
    """trains a novice of the initial pool (iteration -1)"""
    DEMONSTRATOR = "demonstrator"
    """evaluates an imported `sb3` demonstrator of the initial pool as it is on the run's
    selection seeds (iteration -1; `model_id` names it); it trains nothing"""
    CANDIDATE = "candidate"
    """trains candidate i of iteration t"""
    FINAL = "final_retrain"
    """trains learner i of the final retraining (ALGORITHM.md 7.2): from scratch under the run's
    final weights, after its last iteration T (iteration T + 1)"""
    SELECTION = "selection"
    """evaluates a candidate of iteration t as it is on more selection seeds, one round of a
    sequential learner choice (ALGORITHM.md section 7.2; `model_id` names the evaluated model);
    it trains nothing"""
    REPORT = "report"
    """evaluates a learner as it is on held-out report seeds (ALGORITHM.md section 7.1), in jobs
    of at most `orchestrator.jobs.REPORT_CHUNK` episodes numbered by slot: the chosen learner of
    iteration t and, after the last iteration, the run's result (iteration t); `model_id` names
    the evaluated model; it trains nothing"""
    POOL_REPORT = "pool_report"
    """evaluates a member of R as it is on held-out report seeds, as `REPORT` does a learner
    (iteration -1); it trains nothing"""

    @property
    def trains(self) -> bool:
        """Its job trains a model (and then evaluates it); otherwise it evaluates one as it is."""
        return self in TRAINING_KINDS

    @property
    def held_out(self) -> bool:
        """Its episodes are held-out report episodes, which no decision reads."""
        return self in HELD_OUT_KINDS


TRAINING_KINDS = (JobKind.POOL, JobKind.CANDIDATE, JobKind.FINAL)
REFERENCE_POOL_KINDS = (JobKind.POOL, JobKind.DEMONSTRATOR)
"""The kinds of the pool stage's jobs, which make R: novices trained, demonstrators evaluated."""
HELD_OUT_KINDS = (JobKind.REPORT, JobKind.POOL_REPORT)


class ResultKind(StrEnum):
    """Which kind of model a run's result is (`runs.result_kind`, ALGORITHM.md 7.2)."""

    BEST_SO_FAR = "best_so_far"
    """the best learner of the run's iterations"""
    FINAL_RETRAIN = "final_retrain"
    """a learner of the final retraining, which beat the best-so-far model by the same rule"""


class IterationState(StrEnum):
    TRAINING = "training"
    """its candidates are scheduled; the update is not written yet"""
    UPDATED = "updated"
    """the update, the metrics and the next iteration are written"""


class PoolEventKind(StrEnum):
    JOIN = "join"
    LEAVE = "leave"


class EpisodePurpose(StrEnum):
    """Which seeds an evaluation episode ran on (ALGORITHM.md section 7.1)."""

    SELECTION = "selection"
    """the M common seeds every decision reads"""
    REPORT = "report"
    """held-out seeds, disjoint from the selection seeds: only reported, never decided on"""


class ModelOrigin(StrEnum):
    """Where a model came from (`models.origin`)."""

    POOL = "pool_init"
    CANDIDATE = "candidate"
    FINAL = "final_retrain"
    """a learner of the final retraining (ALGORITHM.md 7.2)"""
    TRAIN = "train"
    """`minsub-orch train`, outside any run"""
    IMPORT_SB3 = "import_sb3"
    """a demonstrator brought in as a stable-baselines3 model (`kind = "sb3"`): stored as an
    artifact of the run and evaluated like a novice (docs/DEMONSTRATIONS.md)"""
    ACTIONS = "actions"
    """a demonstrator brought in as recorded actions, replayed from their reset seeds: its own
    episodes only, no policy (`algo = "none"`)"""
    MINARI = "minari"
    """a demonstrator brought in as a Minari dataset, replayed the same way: no policy"""
    FEATURES = "features"
    """a demonstrator brought in as a table of per-episode costs, used as given: no policy"""
