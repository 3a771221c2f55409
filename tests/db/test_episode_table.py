"""`EpisodeTable`, the columnar read of episodes, and `cost_matrix`, the costs as a matrix."""

from __future__ import annotations

import numpy as np

from db.repository import EpisodeTable, cost_matrix


def table(model_ids: list[int], components: tuple[str, ...] = ("a",)) -> EpisodeTable:
    n = len(model_ids)
    return EpisodeTable(
        model_ids=np.array(model_ids, dtype=np.int64),
        seed_index=np.arange(n, dtype=np.int64),
        lengths=np.full(n, 10, dtype=np.int64),
        horizons=np.full(n, 10, dtype=np.int64),
        failed=np.zeros(n, dtype=bool),
        returns=np.arange(n, dtype=float),
        components=components,
        costs=np.arange(n * len(components), dtype=float).reshape(n, len(components)),
    )


def test_by_model_splits_contiguous_rows_per_model() -> None:
    parts = table([3, 3, 5, 8, 8, 8]).by_model()
    assert list(parts) == [3, 5, 8]
    assert [len(p) for p in parts.values()] == [2, 1, 3]
    assert parts[8].returns.tolist() == [3.0, 4.0, 5.0]
    assert parts[5].costs.tolist() == [[2.0]] and parts[5].components == ("a",)


def test_by_model_of_no_episodes_is_empty() -> None:
    assert table([]).by_model() == {}


def test_cost_columns_are_in_the_order_asked_and_nan_where_not_stored() -> None:
    columns = table([1, 1], ("a", "b")).cost_columns(["b", "z", "a"])
    assert columns[:, [0, 2]].tolist() == [[1.0, 0.0], [3.0, 2.0]]
    assert np.isnan(columns[:, 1]).all()


def test_concatenate_keeps_every_component_and_fills_the_missing_with_nan() -> None:
    joined = EpisodeTable.concatenate([table([1, 1], ("a", "b")), table([2], ("b", "c"))])
    assert joined.model_ids.tolist() == [1, 1, 2]
    assert joined.components == ("a", "b", "c")
    assert joined.costs[:, 1].tolist() == [1.0, 3.0, 0.0]
    assert np.isnan(joined.costs[2, 0]) and np.isnan(joined.costs[:2, 2]).all()
    assert joined.costs[2, 2] == 1.0


def test_concatenate_of_nothing_is_an_empty_table() -> None:
    empty = EpisodeTable.concatenate([])
    assert len(empty) == 0 and empty.components == () and empty.costs.shape == (0, 0)
    assert empty.cost_columns(["a"]).shape == (0, 1)


def test_cost_matrix_takes_components_in_the_order_first_met() -> None:
    components, matrix = cost_matrix([{"b": 1.0, "a": 2}, {"a": None, "c": 3.5}])
    assert components == ("b", "a", "c")
    assert matrix.dtype == np.float64 and matrix.shape == (2, 3)
    assert matrix[0, :2].tolist() == [1.0, 2.0] and matrix[1, 2] == 3.5
    assert np.isnan(matrix[0, 2]) and np.isnan(matrix[1, :2]).all()
    assert cost_matrix([])[1].shape == (0, 0)
