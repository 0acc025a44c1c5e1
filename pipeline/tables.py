"""Result tables: CSV through the csv module (numbers as numbers, an interval as its mean, low
and high columns) for programs, Markdown for people; the report renders the CSV."""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

# A row: a mapping of column -> cell, or a frozen dataclass whose fields are the columns.
Row = Mapping[str, Any] | Any


def records(rows: Sequence[Row]) -> list[Mapping[str, Any]]:
    return [_record(r) for r in rows]


def _record(row: Any) -> Mapping[str, Any]:
    if dataclasses.is_dataclass(row) and not isinstance(row, type):
        return dataclasses.asdict(row)
    return row


def markdown_table(rows: Sequence[Row]) -> str:
    rows = records(rows)
    columns = list(rows[0])
    markdown = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    return markdown + "".join("| " + " | ".join(str(r[c]) for c in columns) + " |\n" for r in rows)


def write_csv(rows: Sequence[Row], path: Path) -> Path:
    """Rows with the same keys through the csv module (quoted where a cell needs it)."""
    rows = records(rows)
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_table(
    rows: Sequence[Row],
    directory: Path,
    stem: str,
    csv_rows: Sequence[Row] | None = None,
) -> tuple[Path, Path, str]:
    """<stem>.md of `rows` and <stem>.csv of `csv_rows` (default: the same rows); returns
    both paths and the markdown."""
    markdown = markdown_table(rows)
    md_path = directory / f"{stem}.md"
    md_path.write_text(markdown)
    csv_path = write_csv(csv_rows or rows, directory / f"{stem}.csv")
    return md_path, csv_path, markdown


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of a CSV the pipeline wrote."""
    with path.open(newline="") as file:
        header, *rows = list(csv.reader(file))
    return header, rows


def _number(cell: str) -> float | None:
    try:
        return float(cell)
    except ValueError:
        return None


def _shown(cell: str) -> str:
    value = _number(cell)
    return cell if value is None else f"{value:.4g}"


def intervals_joined(header: list[str], rows: list[list[str]]) -> tuple[list[str], list[list[str]]]:
    """For display: each `<x>_mean<s>`, `<x>_ci_low<s>`, `<x>_ci_high<s>` column triple becomes
    one column `<x><s>` reading "mean [low, high]"; other numbers are shown to 4 digits."""
    out_header: list[str] = []
    picks: list[tuple[int, ...]] = []
    for index, name in enumerate(header):
        stem, _, suffix = name.partition("_mean")
        low, high = f"{stem}_ci_low{suffix}", f"{stem}_ci_high{suffix}"
        if name == "mean" and {"ci_low", "ci_high"} <= set(header):
            out_header.append("mean [95% CI]")
            picks.append((index, header.index("ci_low"), header.index("ci_high")))
        elif name.endswith(f"_mean{suffix}") and low in header and high in header:
            out_header.append(f"{stem}{suffix}")
            picks.append((index, header.index(low), header.index(high)))
        elif not any(part in name for part in ("ci_low", "ci_high")):
            out_header.append(name)
            picks.append((index,))
    shown = []
    for row in rows:
        cells = []
        for pick in picks:
            if len(pick) == 3:
                m, lo, hi = (_number(row[i]) for i in pick)
                joined = m is not None and lo is not None and hi is not None
                cells.append(f"{m:.1f} [{lo:.1f}, {hi:.1f}]" if joined else "-")
            else:
                cells.append(_shown(row[pick[0]]))
        shown.append(cells)
    return out_header, shown
