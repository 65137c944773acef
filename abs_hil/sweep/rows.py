"""The rows of a sweep on disk, in ``--out DIR``:

- ``rows.jsonl``, the journal: one JSON object a row, appended and flushed as each row
  comes, so an interrupted sweep (Ctrl-C, SIGTERM, even SIGKILL) keeps every finished
  row; a last line cut short by a kill is dropped when read;
- ``rows.parquet``, the table (pyarrow, schema from ``cells.ROW_TYPES``), rewritten from
  the journal at the end of every sweep, interrupted or not.

A row's key is ``cells.KEY_COLUMNS`` with the family spec's hash: ``--resume`` keeps the
journal's ok rows, runs the other cells (failed ones again: their row is replaced), and
refuses a journal whose rows come from another spec.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from abs_common.errors import ConfigError
from abs_common.process import json_clean

from .cells import KEY_COLUMNS, ROW_COLUMNS, ROW_TYPES

JOURNAL = "rows.jsonl"
TABLE = "rows.parquet"
SCENARIO_FOLDER = "scenarios"
SUMMARY = "summary.json"


def row_key(row: Mapping[str, Any]) -> tuple[Any, ...]:
    return tuple(row[k] for k in KEY_COLUMNS)


def read_journal(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a journal, in the order written; a cut-short last line is dropped.

    Raises:
        ConfigError: a line other than the last is not a row.
    """
    rows: list[dict[str, Any]] = []
    for number, row in read_json_lines(path, "a JSON row (the file is not a sweep's journal)"):
        if not isinstance(row, dict) or any(k not in row for k in (*KEY_COLUMNS, "spec_hash", "status")):
            raise ConfigError(f"{path}:{number}", f"a row with {', '.join(KEY_COLUMNS)}, spec_hash and status")
        rows.append(row)
    return rows


def read_json_lines(path: str | Path, expected: str) -> list[tuple[int, Any]]:
    """(line number, value) of each non-blank JSON line of ``path`` (a journal: the sweep's
    rows, the tuner's evaluation records); a last line cut short (the one being written when
    the process was killed) is dropped.

    Raises:
        ConfigError: a line other than the last is not JSON (``expected`` says what it should be).
    """
    values: list[tuple[int, Any]] = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            values.append((number, json.loads(line)))
        except json.JSONDecodeError as exc:
            if number == len(lines):
                break
            raise ConfigError(f"{path}:{number}", expected) from exc
    return values


def latest(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per key, the last written (a rerun replaces a failed row), in first-seen order."""
    out: dict[tuple[Any, ...], dict[str, Any]] = {}
    for row in rows:
        key = row_key(row)
        out.pop(key, None)
        out[key] = dict(row)
    return list(out.values())


def resume_rows(journal: Path, spec_hash: str, family: str,
                digests: Mapping[tuple[str, str], str] | None = None) -> list[dict[str, Any]]:
    """The journal's rows, checked to come from the spec ``spec_hash`` and, for each
    (controller, gains) of ``digests``, from that preset's values (``gains_digest``).

    Raises:
        ConfigError: a row from another spec (or generator version), or of a preset whose
            values have changed since (or a row written before rows recorded them).
    """
    rows = latest(read_journal(journal))
    others = sorted({str(r["spec_hash"]) for r in rows} - {spec_hash})
    if others:
        raise ConfigError("--resume", f"rows of the family spec {family} (hash {spec_hash}), but {journal} holds "
                          f"rows of spec {', '.join(others)}: another spec or generator; give another --out")
    for (controller, gains), digest in (digests or {}).items():
        stale = sorted({str(r.get("gains_digest")) for r in rows
                        if r["controller"] == controller and r["gains"] == gains} - {digest})
        if stale == ["None"]:
            raise ConfigError("--resume", f"rows of {controller}:{gains} that record its values (digest {digest}), "
                              f"but {journal} holds rows of that preset written before rows recorded them: they "
                              "cannot be told from another preset's; give another --out")
        if stale:
            raise ConfigError("--resume", f"rows of {controller}:{gains} with its values now (digest {digest}), but "
                              f"{journal} holds rows of that preset with other values (digest "
                              f"{', '.join(d for d in stale if d != 'None')}): the preset has changed since; give "
                              "another --out")
    return rows


class Journal:
    """Appends rows to ``rows.jsonl``, one flushed line each; a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fh: IO[str] | None = None

    def __enter__(self) -> Journal:
        self._fh = open(self.path, "a", encoding="utf-8")
        return self

    def write(self, row: Mapping[str, Any]) -> None:
        assert self._fh is not None, "Journal used outside its with block"
        self._fh.write(json.dumps(json_clean(dict(row)), separators=(",", ":")) + "\n")
        self._fh.flush()

    def __exit__(self, *exc: object) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _schema() -> Any:
    import pyarrow as pa

    types = {"string": pa.string(), "float": pa.float64(), "int": pa.int64(), "bool": pa.bool_()}
    return pa.schema([(name, types[kind]) for name, kind in ROW_TYPES.items()])


def write_table(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """The rows as a Parquet file (written beside and renamed: a reader never sees half a file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = _schema()
    columns = {name: [_cell(row.get(name), ROW_TYPES[name]) for row in rows] for name in ROW_COLUMNS}
    table = pa.table(columns, schema=schema)
    target = Path(path)
    tmp = target.with_name(target.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(target)
    return target


def _cell(value: Any, kind: str) -> Any:
    if value is None:
        return None
    if kind == "float":
        number = float(value)
        return number if math.isfinite(number) else None
    if kind == "int":
        return int(value)
    if kind == "bool":
        return bool(value)
    return str(value)


def read_table(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a Parquet rows file, as dicts (NaN and missing values are None)."""
    import pyarrow.parquet as pq

    return [dict(r) for r in pq.read_table(path).to_pylist()]
