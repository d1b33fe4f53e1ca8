"""Reading tables with pyarrow, with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError


def read_table(path: Path, columns: list[str] | None = None):
    """CSV (``.csv``), parquet (``.parquet``/``.pq``) or feather (``.feather``/``.arrow``) -> pyarrow Table."""
    import pyarrow as pa

    path = Path(path)
    if not path.exists():
        raise KinpriorInputError(f"{path}: file does not exist", str(path))
    if path.is_dir():
        raise KinpriorInputError(f"{path}: is a directory, expected a file", str(path))
    if path.stat().st_size == 0:
        raise KinpriorInputError(f"{path}: file is empty", str(path))
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            import pyarrow.csv as pcsv

            # pyarrow infers the types; a column with a stray word stays text and is checked
            # value by value (with its row number) in numeric_column
            table = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(strings_can_be_null=True))
        elif suffix in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            table = pq.read_table(path, columns=columns)
        elif suffix in (".feather", ".arrow", ".ipc"):
            import pyarrow.feather as feather

            table = feather.read_table(path, columns=columns)
        else:
            raise KinpriorInputError(
                f"{path}: unknown table format {suffix!r}; expected .csv, .parquet or .feather", str(path)
            )
    except KinpriorInputError:
        raise
    except (pa.ArrowInvalid, pa.ArrowIOError, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise KinpriorInputError(f"{path}: cannot be read as a table: {first}", str(path)) from None
    return table


def require_columns(table, path: Path, required: list[str | tuple[str, ...]]) -> None:
    """Each entry is a column name or a tuple of alternatives."""
    names = set(table.column_names)
    missing = []
    for req in required:
        options = (req,) if isinstance(req, str) else req
        if not any(o in names for o in options):
            missing.append(" or ".join(options))
    if missing:
        raise KinpriorInputError(
            f"{path}: missing column(s) {', '.join(missing)}; found {', '.join(table.column_names) or 'none'}",
            missing[0],
        )


def numeric_column(table, name: str, path: Path, allow_null: bool, dtype=np.float64) -> np.ndarray:
    """A column as numbers; nulls become NaN when allowed. A non-numeric value raises an error
    naming the column, the row (1-based, header excluded) and the value."""
    import pyarrow as pa
    import pyarrow.compute as pc

    col = table.column(name)
    if pa.types.is_integer(col.type) or pa.types.is_floating(col.type) or pa.types.is_boolean(col.type):
        arr = col.to_numpy(zero_copy_only=False)
        if dtype is np.int64 and pa.types.is_integer(col.type):
            if col.null_count:
                row = int(np.flatnonzero(pc.is_null(col).to_numpy(zero_copy_only=False))[0]) + 1
                raise KinpriorInputError(f"{path}: column {name}, row {row}: empty value", name)
            return arr.astype(np.int64)
        values = np.asarray(arr, dtype=np.float64)
    else:
        raw = col.to_pylist()
        values = np.empty(len(raw))
        for i, item in enumerate(raw):
            if item is None or (isinstance(item, str) and item.strip() == ""):
                values[i] = np.nan
                continue
            try:
                values[i] = float(item)
            except (TypeError, ValueError):
                raise KinpriorInputError(
                    f"{path}: column {name}, row {i + 1}: {item!r} is not a number", name
                ) from None
        if dtype is np.int64:
            if np.isnan(values).any():
                row = int(np.flatnonzero(np.isnan(values))[0]) + 1
                raise KinpriorInputError(f"{path}: column {name}, row {row}: empty value", name)
            return values.astype(np.int64)
    if not allow_null and np.isnan(values).any():
        row = int(np.flatnonzero(np.isnan(values))[0]) + 1
        raise KinpriorInputError(f"{path}: column {name}, row {row}: empty or NaN value", name)
    if np.isinf(values).any():
        row = int(np.flatnonzero(np.isinf(values))[0]) + 1
        raise KinpriorInputError(f"{path}: column {name}, row {row}: infinite value", name)
    return values


def string_column(table, name: str) -> np.ndarray:
    """(N,) object array of column ``name`` as strings, None as ""."""
    return np.array(["" if v is None else str(v) for v in table.column(name).to_pylist()], dtype=object)


def group_rows(keys: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Row indices per key, keys in order of first appearance, rows in file order."""
    uniq, inverse = np.unique(keys.astype(str), return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    bounds = np.cumsum(np.bincount(inverse, minlength=uniq.size))
    starts = np.concatenate([[0], bounds[:-1]])
    groups = [(str(uniq[g]), order[starts[g] : bounds[g]]) for g in range(uniq.size)]
    groups.sort(key=lambda item: item[1][0])
    return groups
