"""SQL views for users (docs/SQL.md). Plain SQL that SQLite and PostgreSQL both accept."""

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
