"""How often the sequential rule of ALGORITHM.md 7.2 keeps the truly best candidate, and what it
spends, against a fixed M (docs/DESIGN-NOTES.md, "Deciding on enough evidence").

Candidates with known means and noise, drawn like the campaign's BipedalWalker candidates
(results/results.db, selection and report episodes of candidate models): an episode that does
not fall returns N(mu_i, 12) (mu_i ~ N(290, 8)), one that falls N(30, 77), and candidate i
falls with probability p_i ~ U(0, p_max). p_max = 0.5 and 0.7 give a standard deviation of true
means across candidates of about 38 and 53 points: the campaign's 33 to 56 within an iteration
(the measured within-model spread is bimodal: 1 to 3 points for a walker that never falls, 110
to 150 for one that sometimes does, which the mixture reproduces). The decision
statistic is the mean cost -return / 100 (a linear J); seeds are paired, the noise independent
(the measured correlation of two candidates' returns on the same seeds: median 0.02, mean 0.10).

    python -m bench.selection_simulation [--trials 2000] [--candidates 2 4]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np
from rich.console import Console
from rich.table import Table

from orchestrator.evidence import SelectionRule, contest

EPISODES = 40


def _cost(mean: np.ndarray) -> float:
    return float(mean[0])


def _lowest(means: np.ndarray, contenders: Sequence[int]) -> int:
    return int(np.argmin(means[:, 0]))


def draw(rng: np.random.Generator, candidates: int, p_max: float) -> tuple[np.ndarray, list]:
    """True mean returns `(S,)` and each candidate's `(EPISODES, 1)` episode costs."""
    walk = rng.normal(290.0, 8.0, size=candidates)
    fall = rng.uniform(0.0, p_max, size=candidates)
    truth = (1 - fall) * walk + fall * 30.0
    falls = rng.random((candidates, EPISODES)) < fall[:, None]
    returns = np.where(
        falls,
        rng.normal(30.0, 77.0, (candidates, EPISODES)),
        rng.normal(walk[:, None], 12.0, (candidates, EPISODES)),
    )
    return truth, [(-r / 100.0)[:, None] for r in returns]


def simulate(rule: SelectionRule, candidates: int, p_max: float, trials: int) -> dict[str, float]:
    rng = np.random.default_rng(12345)  # the same candidates for every rule
    kept, survived, regret, spent = 0, 0, [], []
    for _ in range(trials):
        truth, episodes = draw(rng, candidates, p_max)
        if rule.sequential:
            result = contest(episodes, statistic=_cost, choose=_lowest, rule=rule)
            chosen, used = result.leader, sum(result.used(candidates))
            survived += int(np.argmax(truth)) not in result.left_at
        else:
            chosen = int(np.argmin([e[: rule.first].mean() for e in episodes]))
            used = rule.first * candidates
            survived += 1
        kept += chosen == int(np.argmax(truth))
        regret.append(truth.max() - truth[chosen])
        spent.append(used / candidates)
    regrets = np.array(regret)
    return {
        "kept": kept / trials,
        "survived": survived / trials,
        "within5": float(np.mean(regrets <= 5.0)),
        "regret": float(regrets.mean()),
        "episodes": float(np.mean(spent)),
    }


RULES = {
    "fixed M = 5": SelectionRule(5, 5, 5, 0.9),
    "fixed M = 20": SelectionRule(20, 20, 20, 0.9),
    "fixed M = 40": SelectionRule(40, 40, 40, 0.9),
    "sequential 5 + 5 to 20, 0.9": SelectionRule(5, 5, 20, 0.9),
    "sequential 5 + 5 to 40, 0.8": SelectionRule(5, 5, 40, 0.8),
    "sequential 5 + 5 to 40, 0.9": SelectionRule(5, 5, 40, 0.9),
    "sequential 5 + 5 to 40, 0.95": SelectionRule(5, 5, 40, 0.95),
    "sequential 5 + 10 to 40, 0.9": SelectionRule(5, 10, 40, 0.9),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=2000)
    parser.add_argument("--candidates", type=int, nargs="+", default=[2, 4])
    args = parser.parse_args()
    table = Table(title=f"{args.trials} simulated decisions per row")
    columns = ("S", "spread", "rule", "best never left", "keeps best", "within 5", "regret")
    for column in (*columns, "episodes"):
        table.add_column(column, justify="right")
    for s in args.candidates:
        for p_max in (0.5, 0.7):
            for name, rule in RULES.items():
                row = simulate(rule, s, p_max, args.trials)
                table.add_row(
                    str(s), f"p_max {p_max}", name, f"{row['survived']:.3f}",
                    f"{row['kept']:.3f}", f"{row['within5']:.3f}", f"{row['regret']:.1f}",
                    f"{row['episodes']:.1f}",
                )  # fmt: skip
    Console(width=140).print(table)


if __name__ == "__main__":
    main()
