"""CSV files as FORMATS.md "CSV conventions" has them: the one writer of every CSV the program writes.

A header row, comma-separated, ``.`` as the decimal point, ``\\n`` line ends,
fields quoted only where they must be (:data:`csv.QUOTE_MINIMAL`), and a
missing number (NaN, or None) an empty field. Floats are written with a printf
format (``"%.4f"``: 0.1 um in mm) or, with ``float_format=None``, as the
shortest text that reads back to the same float (``repr``); infinities stay
``inf`` / ``-inf`` (a number, not a gap). Integers and text are written as
they are, booleans as ``True`` / ``False``.
"""
import csv
import io
import math
from collections.abc import Iterable, Sequence
from numbers import Integral, Real
from pathlib import Path

import numpy as np

from sportspose.protocols.files import StrPath, write_text_atomic

DEFAULT_FLOAT_FORMAT = "%.4f"


def csv_field(value: object, float_format: str | None = DEFAULT_FLOAT_FORMAT) -> str:
    """One value as its CSV field text (before quoting): a missing number is ``""``.

    Parameters
    ----------
    value : object
        A Python or numpy scalar, or text.
    float_format : str or None
        printf format of floats; None: ``repr`` (round-trips exactly).
    """
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, Integral):
        return str(int(value))
    if isinstance(value, Real):
        v = float(value)
        if math.isnan(v):
            return ""
        return repr(v) if float_format is None else float_format % v
    return str(value)


def csv_text(header: Sequence[str], rows: Iterable[Sequence[object]], *,
             float_format: str | None = DEFAULT_FLOAT_FORMAT) -> str:
    """The CSV text of a header and rows (see the module docstring for the convention).

    Parameters
    ----------
    header : sequence of str, length n_columns
    rows : iterable of sequences, each of length n_columns
    float_format : str or None, keyword-only

    Raises
    ------
    ValueError
        A row whose length differs from the header's.
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(list(header))
    n = len(header)
    for i, row in enumerate(rows):
        if len(row) != n:
            raise ValueError(f"CSV row {i} has {len(row)} fields but the header has {n}")
        writer.writerow([csv_field(v, float_format) for v in row])
    return buf.getvalue()


def write_csv(path: StrPath, header: Sequence[str], rows: Iterable[Sequence[object]], *,
              float_format: str | None = DEFAULT_FLOAT_FORMAT, within: StrPath | None = None) -> Path:
    """Write a CSV file atomically (:func:`csv_text`); returns ``path`` as a Path.

    Parameters
    ----------
    path : path
    header : sequence of str, length n_columns
    rows : iterable of sequences, each of length n_columns
    float_format : str or None, keyword-only
        printf format of floats (default ``"%.4f"``); None: ``repr``.
    within : path, optional
        The output folder ``path`` must resolve inside.
    """
    write_text_atomic(path, csv_text(header, rows, float_format=float_format), within=within)
    return Path(path)


__all__ = ["DEFAULT_FLOAT_FORMAT", "csv_field", "csv_text", "write_csv"]
