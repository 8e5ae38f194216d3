"""What every command's output shares: strict JSON, and an ``--out`` folder checked before
any work.

* :func:`json_text` -- JSON with NaN and infinities written as ``null`` (``json.dumps``
  writes a bare ``NaN``, which is not JSON: strict readers, ``jq`` and browsers refuse it).
* :func:`prepare_out` -- the ``--out`` folder of ``flexilc optimum``, ``robustness``,
  ``bench`` and ``compare``, checked (and made) before the work, with the messages
  ``flexilc run`` gives: a file, a folder that cannot be written, an output of another
  command, or one of the same command without ``--overwrite``. Each command checks its
  other arguments before the folder is made (a refused command leaves none behind);
  :func:`check_out` checks without making it, for a command that checks the folder first.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

from .core import ConfigurationError

__all__ = ["json_text", "check_out", "prepare_out", "OUTPUT_KINDS"]

# the files that mark a folder as one command's output (its own are replaced with
# --overwrite; another command's are never written over)
OUTPUT_KINDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "run": ("the run of `flexilc run`", ("config.toml", "laps.csv", "trajectories.csv",
                                          "iterations.csv", "summary.json",
                                          "checkpoint.npz")),
    "robustness": ("a robustness table", ("robustness.csv", "robustness.json",
                                           "robustness.png")),
    "optimum": ("a best lap of `flexilc optimum`", ("optimum.json", "optimum_lap.csv",
                                                    "optimum.png")),
    "compare": ("a comparison", ("compare.csv", "compare.json", "compare.png")),
    "bench": ("a benchmark table", ("bench.csv",)),
}


def _finite(value):
    """``value`` with every float that is NaN or infinite replaced by None (recursively)."""
    if isinstance(value, float):  # numpy's float64 is a float too
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(item) for item in value]
    if hasattr(value, "tolist") and hasattr(value, "ndim"):  # a numpy array or scalar
        return _finite(value.tolist())
    return value


def json_text(data, indent: int | None = 2) -> str:
    """``data`` as JSON text, NaN and +-inf as ``null``, ending with a newline.

    Parameters
    ----------
    data : dict, list or scalar
        What to write; numpy scalars are written as Python numbers.
    indent : int, optional
        As :func:`json.dumps` (None: one line).

    Returns
    -------
    str
        Valid JSON (``allow_nan=False`` would raise on anything left over).
    """
    return json.dumps(_finite(data), indent=indent, allow_nan=False) + "\n"


def check_out(out: str | Path, kind: str, *, overwrite: bool = False,
              replaceable: bool = True) -> Path:
    """Check the ``--out`` folder of a command as :func:`prepare_out` does, making nothing.

    For a command that checks its other arguments after the folder and before making it
    (a refused command leaves no empty folder behind). A folder that does not exist yet is
    judged by its nearest existing parent: that must be a folder this process may write.

    Parameters
    ----------
    out : str or Path
        The folder.
    kind : str
        As :func:`prepare_out`.
    overwrite, replaceable : bool
        As :func:`prepare_out`.

    Returns
    -------
    Path
        The folder (not made).

    Raises
    ------
    ConfigurationError
        As :func:`prepare_out`.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigurationError(f"--out {out}: is a file, not a folder")
    what, own = OUTPUT_KINDS[kind]
    if out.is_dir():
        for other, (name, files) in OUTPUT_KINDS.items():
            found = _present(out, files)
            if other != kind and found:
                raise ConfigurationError(
                    f"--out {out} holds {name} ({', '.join(found)}); flexilc {kind} writes "
                    f"{', '.join(own)}: give it another folder")
        found = _present(out, own)
        if found and replaceable and not overwrite:
            raise ConfigurationError(f"--out {out} already holds {what} ({', '.join(found)}); "
                                     f"replace it with --overwrite")
    parent = out.absolute()
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigurationError(f"--out {out}: cannot write there (not a folder: {parent})")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigurationError(f"--out {out}: cannot write there (permission denied: "
                                 f"{parent})")
    return out


def prepare_out(out: str | Path, kind: str, *, overwrite: bool = False,
                replaceable: bool = True) -> Path:
    """Check the ``--out`` folder of a command before its work, and make it.

    Parameters
    ----------
    out : str or Path
        The folder.
    kind : str
        The command's entry of :data:`OUTPUT_KINDS` ('robustness', 'optimum', 'compare',
        'bench').
    overwrite : bool
        Replace an output of the same kind already there (``--overwrite``).
    replaceable : bool
        False: the command replaces its own files without asking (``flexilc bench``), so
        only the folder itself is checked.

    Returns
    -------
    Path
        The folder, which exists and can be written.

    Raises
    ------
    ConfigurationError
        ``out`` is a file, cannot be made or written, holds another command's output (even
        with ``overwrite``), or this command's without ``overwrite``.
    """
    out = check_out(out, kind, overwrite=overwrite, replaceable=replaceable)
    make_writable(out)
    return out


def make_writable(out: Path) -> None:
    """Create the folder ``out`` and write (and remove) a probe file in it: a folder that
    cannot be written is named before any work, not after it.

    Parameters
    ----------
    out : Path
        The folder.

    Raises
    ------
    ConfigurationError
        The folder cannot be made or written (``--out OUT: cannot write there (...)``).
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".flexilc-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise ConfigurationError(f"--out {out}: cannot write there ({reason})") from error


def _present(out: Path, files: Sequence[str]) -> list[str]:
    return [name for name in files if (out / name).exists()]
