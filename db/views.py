"""SQL views for users (docs/SQL.md). Plain SQL that SQLite and PostgreSQL both accept, except
`support_vectors`, which unnests JSON arrays in each dialect's own way, and
`selection_decisions` (`SELECTION_DECISIONS`), which reads a JSON key in each one's own way."""

# One row per support vector, from the arrays of `support_sets`.
SUPPORT_VECTORS = {
    "sqlite": """
        SELECT s.iteration_id, s.feature, CAST(d.value AS INTEGER) AS demonstration,
               json_extract(s.model_ids, '$[' || d.key || ']') AS model_id,
               json_extract(s.seed_indices, '$[' || d.key || ']') AS seed_index,
               json_extract(s.hinges, '$[' || d.key || ']') AS hinge
        FROM support_sets s, json_each(s.demonstrations) d
    """,
    "postgresql": """
        SELECT s.iteration_id, s.feature, d.value::int AS demonstration,
               (s.model_ids -> (d.ord::int - 1))::text::int AS model_id,
               (s.seed_indices ->> (d.ord::int - 1))::int AS seed_index,
               (s.hinges -> (d.ord::int - 1))::text::float8 AS hinge
        FROM support_sets s,
             json_array_elements_text(s.demonstrations) WITH ORDINALITY AS d(value, ord)
    """,
}


def initial_views(dialect: str) -> dict[str, str]:
    """The views of the first schema (created by migration 0001), for `sqlite` or `postgresql`."""
    if dialect not in SUPPORT_VECTORS:
        raise ValueError(
            f"no views for the {dialect} dialect (minsub-orch supports SQLite and PostgreSQL)"
        )
    return {**VIEWS, "support_vectors": SUPPORT_VECTORS[dialect]}


def views_for(dialect: str) -> dict[str, str]:
    """Every view of the head schema, for `sqlite` or `postgresql`."""
    return {
        **initial_views(dialect),
        **REPORT_VIEWS,
        **DEMONSTRATOR_VIEWS,
        "selection_decisions": SELECTION_DECISIONS[dialect],
        **SELECTION_VIEWS,
    }


VIEWS: dict[str, str] = {
    # One row per (run, model) that was ever in the working set D: when it joined and left.
    "pool_membership": """
        SELECT j.run_id, j.model_id, j.member_rank,
               j.iteration AS joined_after, j.reason AS join_reason,
               l.iteration AS left_after, l.reason AS leave_reason
        FROM pool_events j
        LEFT JOIN pool_events l
          ON l.run_id = j.run_id AND l.model_id = j.model_id AND l.event = 'leave'
        WHERE j.event = 'join'
    """,
    # The working set D as it stood after each iteration (-1: the initial pool R).
    "pool_history": """
        SELECT s.run_id, s.iteration, m.model_id, m.member_rank
        FROM (SELECT id AS run_id, -1 AS iteration FROM runs
              UNION SELECT run_id, "index" AS iteration FROM iterations
              WHERE state = 'updated') s
        JOIN pool_membership m
          ON m.run_id = s.run_id AND m.joined_after <= s.iteration
         AND (m.left_after IS NULL OR m.left_after > s.iteration)
    """,
    # One row per iteration: weights, alphas, support counts, metrics, chosen learner.
    "iteration_summary": """
        SELECT run_id, "index" AS iteration, state, weights, alphas, eta,
               support_counts, subdominance, gamma, gamma_exact, gamma_strict,
               gamma_per_feature, chosen_candidate, chosen_model_id, chosen_return,
               return_mean, return_std, return_iqm, learner_features,
               weights_next, alphas_next, best_model_id, best_iteration
        FROM iterations
    """,
    # One row per candidate training: its features and whether it was the chosen learner.
    "candidate_features": """
        SELECT j.run_id, j.iteration, j.slot AS candidate, j.seed, j.state, j.attempts,
               j.model_id, m.features, m.return_mean,
               CASE WHEN i.chosen_model_id = j.model_id THEN 1 ELSE 0 END AS chosen
        FROM jobs j
        LEFT JOIN models m ON m.id = j.model_id
        LEFT JOIN iterations i ON i.run_id = j.run_id AND i."index" = j.iteration
        WHERE j.kind = 'candidate'
    """,
}

# Views of migration 0005 (held-out report episodes, ALGORITHM.md section 7.1).
REPORT_VIEWS: dict[str, str] = {
    # One row per iteration: what chose the learner beside what was measured on held-out seeds.
    "iteration_reports": """
        SELECT run_id, "index" AS iteration, chosen_model_id,
               gamma AS selection_gamma, report_gamma,
               gamma_exact AS selection_gamma_exact, report_gamma_exact,
               gamma_strict AS selection_gamma_strict, report_gamma_strict,
               chosen_return AS selection_return, report_return_mean AS report_return,
               report_episodes, report_gamma_per_feature
        FROM iterations
        WHERE state = 'updated'
    """,
}

# Views of migration 0006 (demonstrators brought in by the user, docs/DEMONSTRATIONS.md).
DEMONSTRATOR_VIEWS: dict[str, str] = {
    # One row per member of the reference pool R: what it is and where it came from (novices:
    # their artifact; demonstrators: the file the user named, with its sha256).
    "reference_pool": """
        SELECT p.run_id, p.member_rank, p.model_id,
               CASE WHEN d.kind IS NULL THEN 'novice' ELSE d.kind END AS kind,
               d.name, m.origin, m.algo,
               CASE WHEN d.source IS NULL THEN m.artifact_path ELSE d.source END AS source,
               CASE WHEN d.source_hash IS NULL THEN m.artifact_hash
                    ELSE d.source_hash END AS source_hash,
               d.vecnormalize, m.artifact_path, m.artifact_hash, m.features, m.return_mean
        FROM pool_events p
        JOIN models m ON m.id = p.model_id
        LEFT JOIN demonstrators d ON d.run_id = p.run_id AND d.model_id = p.model_id
        WHERE p.event = 'join' AND p.iteration = -1
    """,
}

# One row per candidate, the rounds of its own iteration and what its iteration decided; the
# selection episodes (`{episodes}`) are what 0008 and 0010 tell apart.
_CANDIDATE_DECISIONS = """
        SELECT j.run_id, j.iteration, j.slot AS candidate, j.model_id,
               {episodes},
               (SELECT COUNT(*) FROM jobs s
                WHERE s.run_id = j.run_id AND s.kind = 'selection'
                  AND s.iteration = j.iteration AND s.model_id = j.model_id) AS rounds,
               CASE WHEN i.chosen_model_id = j.model_id THEN 1 ELSE 0 END AS chosen,
               i.gamma AS selection_gamma, i.confident_gamma
        FROM jobs j
        JOIN runs r ON r.id = j.run_id
        LEFT JOIN episode_arrays a
          ON a.model_id = j.model_id AND a.env_id = r.env_id AND a.purpose = 'selection'
        LEFT JOIN iterations i ON i.run_id = j.run_id AND i."index" = j.iteration
        WHERE j.kind = 'candidate'
"""

# `selection_decisions` as migration 0008 made it (deciding on enough evidence, ALGORITHM.md
# section 7.2): every selection episode stored for the candidate's model.
SELECTION_DECISIONS_0008 = _CANDIDATE_DECISIONS.format(episodes='a."count" AS selection_episodes')

# `selection_decisions` of migration 0010: the selection episodes the candidate's learner
# contest compared it on (its iteration's `selection_episodes` for its slot; an iteration stored
# before 0008 has none, and its fixed rule compared every candidate on the run's
# `eval_episodes`), beside all those stored for its model by now (more where it was tested
# again later, as the incumbent of a best-so-far comparison: 0008's view gave these as the
# contest's). JSON is read in each dialect's own syntax.
_CONTEST_EPISODES = """CASE WHEN i.state <> 'updated' OR j.model_id IS NULL THEN NULL
                    WHEN {json_type}(i.selection_episodes) = 'object'
                    THEN CAST({slot_count} AS INTEGER)
                    ELSE CAST({eval_episodes} AS INTEGER) END AS selection_episodes,
               a."count" AS stored_selection_episodes"""
SELECTION_DECISIONS = {
    dialect: _CANDIDATE_DECISIONS.format(episodes=_CONTEST_EPISODES.format(**json))
    for dialect, json in {
        "sqlite": {
            "json_type": "json_type",
            "slot_count": """json_extract(i.selection_episodes, '$."' || j.slot || '"')""",
            "eval_episodes": "json_extract(r.config, '$.eval_episodes')",
        },
        "postgresql": {
            "json_type": "json_typeof",
            "slot_count": "i.selection_episodes ->> CAST(j.slot AS TEXT)",
            "eval_episodes": "r.config ->> 'eval_episodes'",
        },
    }.items()
}

# The other view of migration 0008.
SELECTION_VIEWS: dict[str, str] = {
    # One row per run: its result model and which kind it is (the best-so-far learner, or a
    # learner of the final retraining that beat it), with the result's held-out figures.
    "run_results": """
        SELECT id AS run_id, name, state, best_model_id AS result_model_id, result_kind,
               final_choice, result
        FROM runs
    """,
}
