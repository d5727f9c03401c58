"""CSV columns with their units in the header: ``length_mm``, ``force [N]``, ``d (cm)``.

Calibration data come from load-cell rigs and robots whose software writes whatever unit it
likes; every quantity column therefore carries its unit, and `read_columns` converts it to SI
or says which column, unit or row is wrong.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import TenslabError


class DataFileError(TenslabError):
    """A calibration data file is missing, malformed, or lacks what a fit needs."""


# unit -> factor to SI, per dimension
UNITS = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
    "force": {"N": 1.0, "kN": 1e3, "mN": 1e-3, "kgf": 9.80665, "gf": 9.80665e-3, "lbf": 4.4482216152605},
}
_BRACKETED = re.compile(r"^\s*(?P<name>.*?)\s*[\[(]\s*(?P<unit>[^\])]+?)\s*[\])]\s*$")


def split_header(header: str) -> tuple[str, str | None]:
    """'length_mm' / 'length [mm]' / 'length (mm)' -> ('length', 'mm'); 'edge' -> ('edge', None)."""
    text = str(header).strip()
    match = _BRACKETED.match(text)
    if match:
        return match["name"].strip().lower(), match["unit"]
    name, sep, unit = text.rpartition("_")
    if sep and name and any(unit in table for table in UNITS.values()):
        return name.strip().lower(), unit
    return text.lower(), None


def _unit_hint(name: str, dimension: str) -> str:
    return " or ".join(f"{name}_{u}" for u in UNITS[dimension])


def read_csv(path: str | Path) -> pd.DataFrame:
    path = Path(path)
    try:
        frame = pd.read_csv(path, comment="#", skipinitialspace=True)
    except FileNotFoundError:
        raise DataFileError(f"{path}: no such file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataFileError(f"{path}: not a readable CSV file: {exc}") from None
    if frame.empty:
        raise DataFileError(f"{path}: no data rows")
    return frame


def read_columns(path: str | Path, quantities: dict[str, str], optional: tuple[str, ...] = (),
                 frame: pd.DataFrame | None = None) -> dict[str, np.ndarray | None]:
    """Columns named in `quantities` ({name: dimension}) as float arrays in SI units.

    A column named in `optional` may be absent (-> None) or empty in places (-> NaN);
    others must be present and numeric. NaN checks are the caller's: what is allowed
    depends on the fit.
    """
    path = Path(path)
    frame = read_csv(path) if frame is None else frame
    found = {}
    for header in frame.columns:
        name, unit = split_header(header)
        found.setdefault(name, []).append((header, unit))
    out = {}
    for name, dimension in quantities.items():
        if name not in found:
            unknown_unit = [h for h in frame.columns if str(h).strip().lower().startswith(name + "_")]
            if unknown_unit:
                unit = str(unknown_unit[0]).strip()[len(name) + 1:]
                raise DataFileError(f"{path}: column '{unknown_unit[0]}': unit '{unit}' is not a {dimension} "
                                    f"unit (allowed: {', '.join(UNITS[dimension])})")
            if name in optional:
                out[name] = None
                continue
            raise DataFileError(f"{path}: no column '{name}' (expected {_unit_hint(name, dimension)}); "
                                f"columns are {', '.join(map(str, frame.columns))}")
        if len(found[name]) > 1:
            raise DataFileError(f"{path}: column '{name}' appears more than once "
                                f"({', '.join(h for h, _ in found[name])})")
        header, unit = found[name][0]
        if unit is None:
            raise DataFileError(f"{path}: column '{header}' has no unit; name it {_unit_hint(name, dimension)}")
        if unit not in UNITS[dimension]:
            raise DataFileError(f"{path}: column '{header}': unit '{unit}' is not a {dimension} unit "
                                f"(allowed: {', '.join(UNITS[dimension])})")
        values = pd.to_numeric(frame[header], errors="coerce")
        bad = values.isna() & frame[header].notna()
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise DataFileError(f"{path}: column '{header}', data row {row + 1}: "
                                f"{frame[header].iloc[row]!r} is not a number")
        out[name] = values.to_numpy(dtype=float) * UNITS[dimension][unit]
    return out


def text_column(path, frame: pd.DataFrame, name: str, required: bool = True) -> np.ndarray | None:
    """A column of labels (edge names, spring ids, set names) as strings."""
    matches = [h for h in frame.columns if split_header(h)[0] == name]
    if not matches:
        if required:
            raise DataFileError(f"{path}: no column '{name}'; columns are {', '.join(map(str, frame.columns))}")
        return None
    column = frame[matches[0]]
    if column.isna().any():
        row = int(np.flatnonzero(column.isna().to_numpy())[0])
        raise DataFileError(f"{path}: column '{matches[0]}', data row {row + 1} is empty")
    return column.astype(str).str.strip().to_numpy()


def nan_rows(values: np.ndarray) -> list[int]:
    """1-based data rows holding NaN or infinity, for messages."""
    return [int(i) + 1 for i in np.flatnonzero(~np.isfinite(values))]


def describe_rows(rows: list[int], limit: int = 5) -> str:
    shown = ", ".join(map(str, rows[:limit]))
    return shown + (f" and {len(rows) - limit} more" if len(rows) > limit else "")
