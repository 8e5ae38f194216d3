"""trajectories.csv read a lap at a time, so that a long run's file is never held whole.

A run writes a row to ``trajectories.csv`` per integration step: 0.55 GB at 3000 laps. The
figures draw three of its laps. :func:`index_trajectories` streams the file in chunks of
:data:`CHUNK_BYTES` (split on newlines) and keeps, per run of consecutive rows of one lap,
its lap number and byte range. Every row is checked on the way: its lap number (a whole
number >= 0), that it has the columns used, that the text is UTF-8. Then
:meth:`TrajectoryIndex.rows` parses only the rows of the laps asked for, with ``np.loadtxt``
as before, so the values, and the figures drawn from them, are the same to the bit; the
other values of other laps are not parsed, so not checked either.

Memory: one chunk and its arrays (about 4 times :data:`CHUNK_BYTES`, 1.1 MB measured), 32
bytes a lap for the index, and the parsed rows of the laps asked for.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .core import ConfigurationError

__all__ = ["CHUNK_BYTES", "TrajectoryIndex", "index_trajectories", "utf8"]

# 256 KiB, ~3000 rows: indexing a 0.55 GB file takes 1.3 s at 256 KiB or 1 MiB (10.6 and
# 13.5 ms for a 25-lap run), and a chunk's arrays peak at about 4 times its size
CHUNK_BYTES = 1 << 18
_LONGEST_LINE = 1 << 20  # a "line" longer than this is not a row flexilc wrote
_NEWLINE, _COMMA, _CR = ord("\n"), ord(","), ord("\r")
_DIGITS = 18  # lap numbers of up to 18 digits fit an int64


def utf8(path: Path, data: bytes, offset: int = 0) -> str:
    """``data`` decoded as UTF-8, or a ConfigurationError naming the file and the bad byte.

    Parameters
    ----------
    path : pathlib.Path
        The file ``data`` was read from (for the message).
    data : bytes
        Its bytes, or some of them.
    offset : int
        Where ``data`` starts in the file (for the message).

    Returns
    -------
    str
        The text.
    """
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ConfigurationError(f"{path} is not UTF-8 text (byte 0x{data[error.start]:02x} at "
                                 f"offset {offset + error.start}): it is not a file flexilc "
                                 f"wrote, or it is damaged") from None


@dataclass
class TrajectoryIndex:
    """Where each lap's rows are in trajectories.csv (see :func:`index_trajectories`).

    Parameters
    ----------
    path : pathlib.Path
        The file.
    header : list of str
        Its column names.
    laps, starts, ends, lines : numpy.ndarray of int64
        Per run of consecutive rows of one lap, in file order: its lap number, the byte
        offset of its first row and past its last row's newline, and the line number of its
        first row (1 is the header).
    cut : int or None
        The line number of a row cut short at the end of the file (None if it ends whole);
        the rows before it are indexed.
    last_row : tuple of int
        The byte range of the last whole row, and its line number.
    """

    path: Path
    header: list[str]
    laps: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    lines: np.ndarray
    cut: int | None
    last_row: tuple[int, int, int]
    _parsed: dict[tuple, np.ndarray] = field(default_factory=dict, init=False, repr=False)

    def present(self) -> np.ndarray:
        """The distinct lap numbers of the file, increasing.

        Returns
        -------
        numpy.ndarray of int
            At least one lap (an index is only made of a file with rows).
        """
        return np.unique(self.laps)

    def rows(self, laps, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
        """The given columns of every row of the given laps, in file order.

        Parameters
        ----------
        laps : iterable of int
            Lap numbers; one not in the file gives no rows.
        fields : tuple of str
            Column names of the header.

        Returns
        -------
        dict of str to numpy.ndarray
            One float array per field, the rows of the laps in the order of the file.

        Raises
        ------
        ConfigurationError
            A value of those rows is not a number (naming the line and column).
        """
        columns = [self.header.index(name) for name in fields]
        wanted = np.isin(self.laps, np.fromiter(laps, dtype=np.int64))
        blocks = [self._parse(run, columns) for run in np.flatnonzero(wanted)]
        data = np.concatenate(blocks) if blocks else np.empty((0, len(columns)))
        return {name: data[:, i] for i, name in enumerate(fields)}

    def last(self, fields: tuple[str, ...]) -> dict[str, float]:
        """The given columns of the last whole row.

        Parameters
        ----------
        fields : tuple of str
            Column names of the header.

        Returns
        -------
        dict of str to float
            The row's values.
        """
        start, end, line = self.last_row
        columns = [self.header.index(name) for name in fields]
        row = self._loadtxt(self._read(start, end), columns, line)
        return {name: float(row[-1, i]) for i, name in enumerate(fields)}

    def _read(self, start: int, end: int) -> str:
        with open(self.path, "rb") as handle:
            handle.seek(start)
            return utf8(self.path, handle.read(end - start), start)

    def _parse(self, run: int, columns: list[int]) -> np.ndarray:
        # cached per run: the last lap is read for its check and again to be drawn
        key = (run, tuple(columns))
        if key not in self._parsed:
            text = self._read(int(self.starts[run]), int(self.ends[run]))
            self._parsed[key] = self._loadtxt(text, columns, int(self.lines[run]))
        return self._parsed[key]

    def _loadtxt(self, text: str, columns: list[int], first_line: int) -> np.ndarray:
        try:
            return np.loadtxt(io.StringIO(text, newline=""), delimiter=",", usecols=columns,
                              ndmin=2)
        except ValueError as error:
            raise self._not_a_number(text, columns, first_line, error) from None

    def _not_a_number(self, text: str, columns, first_line: int, error) -> ConfigurationError:
        """Which line and column np.loadtxt could not read (found again in Python)."""
        for number, line in enumerate(text.splitlines(), start=first_line):
            values = line.split(",")
            for i in columns:
                try:
                    float(values[i])
                except ValueError:
                    return ConfigurationError(f"{self.path}, line {number}: "
                                              f"{self.header[i]} {values[i]!r} is not a number")
        return ConfigurationError(f"{self.path}: {error} (row 0 is line {first_line})")


def index_trajectories(path: Path, fields: tuple[str, ...]) -> TrajectoryIndex:
    """Index trajectories.csv by lap in one streaming pass, checking every row.

    The file is read :data:`CHUNK_BYTES` at a time; a chunk is cut after its last newline
    and the rest carried to the next. In each, numpy finds the rows (newlines), their
    fields (commas) and their lap numbers (the digits of the ``lap`` field). Blank lines are
    skipped, as np.loadtxt skips them.

    Parameters
    ----------
    path : pathlib.Path
        The trajectories.csv of a run.
    fields : tuple of str
        The columns the caller will read (``lap`` among them): each must be in the header,
        and every row must have them.

    Returns
    -------
    TrajectoryIndex
        The laps' byte ranges, and where the file is cut short, if it is.

    Raises
    ------
    ConfigurationError
        The file is empty, not UTF-8 text, lacks a column of ``fields``, has no whole row,
        or a row lacks values or has a lap that is not a whole number >= 0 (naming the
        line).
    """
    size = path.stat().st_size
    if size == 0:
        raise ConfigurationError(f"{path} is empty: it should hold a header and a row for each "
                                 f"integration step")
    scan = _Scan(path, fields)
    with open(path, "rb") as handle:
        head = handle.readline(_LONGEST_LINE)
        scan.header(head)
        offset, line, carry = len(head), 2, b""
        if head.endswith(b"\n"):
            while block := handle.read(CHUNK_BYTES):
                data = carry + block if carry else block
                whole = data.rfind(b"\n") + 1
                carry = data[whole:]
                if whole:
                    line = scan.chunk(data, whole, offset, line)
                    offset += whole
                if len(carry) > _LONGEST_LINE:  # line: the number of the carried line
                    raise ConfigurationError(f"{path}, line {line}: longer than "
                                             f"{_LONGEST_LINE} bytes: not a file flexilc wrote")
        else:
            line, carry = 1, head  # the header itself is cut short
    cut = line if carry else None
    if carry:
        utf8(path, carry, offset)
    return scan.index(cut)


class _Scan:
    """The state of :func:`index_trajectories` between chunks."""

    def __init__(self, path: Path, fields: tuple[str, ...]):
        self.path, self.fields = path, fields
        # per run of rows of one lap: lap, first byte, byte past the end, first line; grown
        # by doubling (32 bytes a run: the index's only memory that grows with the file)
        self.runs, self.count = np.empty((256, 4), dtype=np.int64), 0
        self.last_row: tuple[int, int, int] | None = None

    def header(self, head: bytes) -> None:
        self.names = utf8(self.path, head).strip().split(",")
        missing = [name for name in self.fields if name not in self.names]
        if missing:
            raise ConfigurationError(f"{self.path} lacks the column(s) {', '.join(missing)}")
        self.lap_column = self.names.index("lap")
        self.needed = max(self.names.index(name) for name in self.fields) + 1

    def chunk(self, data: bytes, size: int, offset: int, line: int) -> int:
        """Index the whole lines of ``data[:size]`` (starting at byte ``offset``, line
        ``line``); returns the line number after them."""
        a = np.frombuffer(data, dtype=np.uint8, count=size)  # a view: no copy
        if (a >= 0x80).any():  # flexilc writes ASCII: decode only where it is not
            utf8(self.path, data[:size], offset)
        ends = np.flatnonzero(a == _NEWLINE)
        starts = np.concatenate(([0], ends[:-1] + 1))
        carriage = (a[np.maximum(ends - 1, 0)] == _CR) & (ends > starts)  # \r\n line ends
        stops = ends - carriage.astype(np.int64)
        rows = np.flatnonzero(stops > starts)  # blank lines skipped
        next_line = line + len(ends)
        if rows.size == 0:
            return next_line
        starts, stops = starts[rows], stops[rows]
        # with a sentinel past the end, so that a row's next comma always exists
        commas = np.append(np.flatnonzero(a == _COMMA), size)
        first = np.searchsorted(commas, starts)
        values = np.searchsorted(commas, stops) - first + 1
        short = np.flatnonzero(values < self.needed)
        if short.size:
            i = short[0]
            raise ConfigurationError(f"{self.path}, line {line + rows[i]}: {values[i]} values "
                                     f"where the header has {len(self.names)} columns")
        laps = self._laps(data, a, commas, first, starts, stops, values, line + rows)
        # runs of consecutive rows of one lap
        begin = np.flatnonzero(np.concatenate(([True], laps[1:] != laps[:-1])))
        last = np.concatenate((begin[1:], [len(laps)])) - 1
        self._add(np.column_stack((laps[begin], offset + starts[begin],
                                   offset + ends[rows[last]] + 1, line + rows[begin])))
        self.last_row = (offset + int(starts[-1]), offset + int(ends[rows[-1]]) + 1,
                         line + int(rows[-1]))
        return next_line

    def _add(self, runs: np.ndarray) -> None:
        if self.count and self.runs[self.count - 1, 0] == runs[0, 0]:
            self.runs[self.count - 1, 2] = runs[0, 2]  # the lap goes on from the last chunk
            runs = runs[1:]
        if self.count + len(runs) > len(self.runs):
            grown = np.empty((2 * (self.count + len(runs)), 4), dtype=np.int64)
            grown[:self.count] = self.runs[:self.count]
            self.runs = grown
        self.runs[self.count:self.count + len(runs)] = runs
        self.count += len(runs)

    def _laps(self, data, a, commas, first, starts, stops, values, lines) -> np.ndarray:
        """The lap field of each row as an int64: its digits, vectorised; a row whose field
        is not plain digits is read with float() and must be a whole number >= 0."""
        j = self.lap_column
        begin = starts if j == 0 else commas[first + j - 1] + 1
        end = np.where(values > j + 1, commas[first + j], stops)
        length = end - begin
        laps = np.zeros(len(begin), dtype=np.int64)
        plain = (length >= 1) & (length <= _DIGITS)
        for k in range(int(min(length.max(), _DIGITS))):
            inside = k < length
            digit = a[np.minimum(begin + k, len(a) - 1)].astype(np.int64) - ord("0")
            plain &= ~inside | ((digit >= 0) & (digit <= 9))
            laps = np.where(inside, laps * 10 + digit, laps)
        for i in np.flatnonzero(~plain):  # e.g. "3.0": rare, read one by one
            text = data[begin[i]:end[i]].decode("utf-8")
            try:
                value = float(text)
            except ValueError:
                value = -1.0
            if not (0 <= value < 2.0 ** 62 and value == round(value)):  # False for nan
                raise ConfigurationError(f"{self.path}, line {lines[i]}: lap {text!r} is not "
                                         f"a lap number")
            laps[i] = int(value)
        return laps

    def index(self, cut: int | None) -> TrajectoryIndex:
        if self.last_row is None:
            short = f" (line {cut} is cut short)" if cut else ""
            raise ConfigurationError(f"{self.path} has a header but no rows{short}: no lap "
                                     f"was written")
        laps, starts, ends, lines = self.runs[:self.count].T.copy()
        return TrajectoryIndex(self.path, self.names, laps, starts, ends, lines, cut,
                               self.last_row)
