"""One way for every command to print rows or an object: `--format table | json | csv`.

`table` is for people: a rich table on a terminal when it fits, else aligned plain text (one line
per row, which a pipe, a file or `less -S` keeps readable; piped, the data alone, no title).
`json` and `csv` are for programs: values that are JSON in the database (weights, alphas,
features, ...) arrive here as Python objects on every backend (`db.engine.make_readonly_engine`
decodes SQLite's JSON columns, psycopg PostgreSQL's), are written as JSON values in `json` and as
JSON text in a `csv` cell, so that both backends print the same.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from datetime import date, datetime
from decimal import Decimal
from enum import StrEnum
from typing import TYPE_CHECKING, Annotated, Any

import typer

from cli.console import console, fmt, table_box

if TYPE_CHECKING:
    from rich.table import Table

Rows = Sequence[Mapping[str, Any]]

COLUMN_GAP = "  "
"""Between the columns of the plain-text table."""


class OutputFormat(StrEnum):
    """What `--format` accepts."""

    TABLE = "table"
    JSON = "json"
    CSV = "csv"


FormatOption = Annotated[
    OutputFormat,
    typer.Option(
        "--format",
        case_sensitive=False,
        help="table (for people; plain aligned text when not on a terminal), json or csv.",
    ),
]


def _json_default(value: Any) -> Any:
    """What `json.dumps` cannot write by itself: times as ISO 8601, decimals as numbers."""
    if isinstance(value, datetime | date):
        return value.isoformat()
    if isinstance(value, Decimal):
        return float(value)
    return str(value)


def json_text(data: Any, *, indent: int | None = 2) -> str:
    """`data` as JSON (the `json` format; objects and lists stay JSON values)."""
    return json.dumps(data, indent=indent, default=_json_default)


def csv_cell(value: Any) -> str:
    """One CSV cell: empty for NULL, JSON text for an object or a list, else the value's text."""
    if value is None:
        return ""
    if isinstance(value, dict | list):
        return json_text(value, indent=None)
    if isinstance(value, datetime | date):
        return value.isoformat()
    return str(value)


def table_cell(value: Any) -> str:
    """One cell of a table for people: like `csv_cell`, floats to 4 significant digits."""
    if isinstance(value, float):
        return fmt(value)
    return csv_cell(value)


def csv_text(rows: Rows, columns: Sequence[str] | None = None) -> str:
    """`rows` as CSV with a header line: `columns`, by default the keys of the first row."""
    header = list(columns) if columns is not None else list(rows[0]) if rows else []
    if not header:
        return ""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([csv_cell(v) for v in row.values()])
    return buffer.getvalue()


def _cells(rows: Rows) -> list[list[str]]:
    """The header and every row as text cells (tabs and newlines flattened to spaces)."""
    lines = [[str(k) for k in rows[0]]]
    lines += [[table_cell(v) for v in row.values()] for row in rows]
    return [
        [" ".join(c.split()) if ("\n" in c or "\t" in c) else c for c in line] for line in lines
    ]


def plain_text(title: str, rows: Rows) -> str:
    """`rows` as aligned plain text: the title, a header line, one line per row."""
    if not rows:
        return f"{title}\n(none)" if title else "(none)"
    lines = _cells(rows)
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    text = [
        COLUMN_GAP.join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip()
        for line in lines
    ]
    return "\n".join([title, *text] if title else text)


def plain_width(rows: Rows) -> int:
    """How wide `plain_text` (and about as wide a rich table) draws `rows`, in characters."""
    if not rows:
        return 0
    lines = _cells(rows)
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    return sum(widths) + 3 * len(widths) + 1  # rich: a border and two padding spaces per column


def rows_table(title: str, rows: Rows) -> Table:
    """A rich table of `rows` (one column per key of the first row)."""
    from rich.table import Table

    table = Table(title=title, title_justify="left", box=table_box(console))
    if not rows:
        table.add_column("(none)")
        return table
    for key in rows[0]:
        table.add_column(str(key), overflow="fold")
    for row in rows:
        table.add_row(*(table_cell(v) for v in row.values()))
    return table


def print_table(title: str, rows: Rows) -> None:
    """Rows for people: a rich table on a terminal wide enough for it, else aligned plain text
    (a wide result folded into a narrow terminal or a pipe would print one letter per line)."""
    if console.is_terminal and plain_width(rows) <= console.width:
        console.print(rows_table(title, rows))
    else:
        typer.echo(plain_text(title, rows))


def print_rows(
    rows: Rows,
    output: OutputFormat,
    *,
    title: str = "",
    columns: Sequence[str] | None = None,
) -> None:
    """Rows in the chosen format: `print_table` on a terminal (plain text without its title
    elsewhere), a JSON array of objects, or CSV (its header `columns` when given: a query's
    columns are known even when it returns no row)."""
    if output == OutputFormat.JSON:
        typer.echo(json_text(list(rows)))
    elif output == OutputFormat.CSV:
        typer.echo(csv_text(rows, columns), nl=False)
    elif console.is_terminal:
        print_table(title, rows)
    elif rows or columns:
        # Piped or in a file: data alone, the header and one line per row, for `grep`, `awk`
        # and `wc -l` (no title, no "(none)").
        typer.echo(plain_text("", rows) if rows else COLUMN_GAP.join(columns or []))
