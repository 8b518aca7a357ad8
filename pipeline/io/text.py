"""Reading text files with checks that name the file, the line or key, and what was expected:
UTF-8 text, TOML keys of the right type and range, CSV rows and their numbers."""
import codecs
import csv
import io
import math
import re
import tomllib
from pathlib import Path
from pipeline.errors import InputError


_REQUIRED = object()


# ----------------------------------------------------------------------------------------- reading
def read_text(path):
    """The text of an input file, UTF-8 with or without a byte-order mark.

    Every failure is an :class:`InputError` naming the file (and the line of a bad byte): missing,
    a directory, unreadable, UTF-16, not UTF-8, or holding a NUL character.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory; expected a file") from None
    except PermissionError:
        raise InputError(path, "cannot be read: permission denied") from None
    except OSError as e:
        raise InputError(path, f"cannot be read: {e.strerror or e}") from None
    if data[:2] in (codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE):
        raise InputError(path, "is UTF-16 text; expected UTF-8 (save the file as UTF-8)", 1)
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise InputError(path, f"byte 0x{data[e.start]:02x} is not UTF-8 text; expected a UTF-8 file "
                         "(with or without BOM)", line) from None
    if "\x00" in text:
        raise InputError(path, "holds a NUL character; expected a text file", text[:text.index("\x00")].count("\n") + 1)
    return text


def read_toml(path):
    """A TOML file as a dict; bad encoding or syntax is an :class:`InputError` with its line."""
    path = Path(path)
    try:
        return tomllib.loads(read_text(path))
    except tomllib.TOMLDecodeError as e:
        line = getattr(e, "lineno", None)
        raise InputError(path, f"not valid TOML: {e.msg if hasattr(e, 'msg') else e}", line) from None


def toml_line(path, key):
    """The line of ``key = …`` in a TOML file (the last component of a dotted key), else None."""
    leaf = re.escape(str(key).split(".")[-1].split("[")[0])
    try:
        for i, ln in enumerate(Path(path).read_text(errors="replace").splitlines(), start=1):
            if re.match(rf"\s*\"?{leaf}\"?\s*=", ln) or re.match(rf"\s*\[\[?\s*{leaf}\s*\]", ln):
                return i
    except OSError:
        pass
    return None


def _bad(path, key, message):
    return InputError(path, f"key '{key}' {message}", toml_line(path, key))


def toml_get(d, key, path, kind, where="", default=_REQUIRED, lo=None, hi=None, unit=""):
    """The value of ``key`` in the TOML table ``d``, checked.

    ``kind`` is one of ``"str"``, ``"number"`` (finite, int or float, not bool; optional range
    ``lo``–``hi`` in ``unit``), ``"bool"``, ``"table"``, ``"tables"`` (an array of tables), ``"strs"`` (a
    list of strings), or an int n: a list of n finite numbers. A missing key with a default gives
    the default; otherwise every mismatch is an :class:`InputError` naming file, key and line.
    """
    full = f"{where}{key}"
    if not isinstance(d, dict) or key not in d:
        if default is not _REQUIRED:
            return default
        raise InputError(path, f"missing key '{full}'", toml_line(path, where.rstrip(".")) if where else None)
    v = d[key]
    if kind == "str":
        if not isinstance(v, str) or not v.strip():
            raise _bad(path, full, f"= {_short(v)}: expected a non-empty string")
        return v.strip()
    if kind == "number":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _bad(path, full, f"= {_short(v)}: expected a finite number{_range_text(lo, hi, unit)}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise _bad(path, full, f"= {v!r}: expected a number{_range_text(lo, hi, unit)}")
        return float(v)
    if kind == "bool":
        if not isinstance(v, bool):
            raise _bad(path, full, f"= {_short(v)}: expected true or false")
        return v
    if kind == "table":
        if not isinstance(v, dict):
            raise _bad(path, full, f"= {_short(v)}: expected a table [{full}]")
        return v
    if kind == "tables":
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise _bad(path, full, f"= {_short(v)}: expected [[{full}]] blocks")
        return v
    if kind == "strs":
        if not isinstance(v, list) or not all(isinstance(x, str) and x.strip() for x in v):
            raise _bad(path, full, f"= {_short(v)}: expected a list of non-empty strings")
        return [x.strip() for x in v]
    n = int(kind)
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise _bad(path, full, f"= {_short(v)}: expected {n} finite numbers [{', '.join('…' * n)}]")
    return [float(x) for x in v]


def _short(v, n=60):
    r = repr(v)
    return r if len(r) <= n else r[:n] + "…"


def _range_text(lo, hi, unit):
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        return f" in [{lo:g}, {hi:g}]{u}"
    if lo is not None:
        return f" ≥ {lo:g}{u}"
    if hi is not None:
        return f" ≤ {hi:g}{u}"
    return ""


def csv_rows(path, columns):
    """Rows of a CSV as (line_number, dict); checks the header and the number of fields of each row.

    Blank lines are skipped. A row with fewer or more fields than the header, a field longer than
    the csv module's limit (131,072 characters) or any other malformed CSV is an
    :class:`InputError` with its line.
    """
    path = Path(path)
    reader = csv.reader(io.StringIO(read_text(path)))
    try:
        header = next(reader, None)
        if header is None:
            raise InputError(path, f"empty file; expected the header {','.join(columns)}", 1)
        header = [h.strip() for h in header]
        missing = [c for c in columns if c not in header]
        if missing:
            raise InputError(path, f"missing columns {missing}; expected header {','.join(columns)}", 1)
        twice = sorted({h for h in header if header.count(h) > 1 and h})
        if twice:
            raise InputError(path, f"columns {twice} appear more than once in the header", 1)
        for row in reader:
            if not row or (len(row) == 1 and not row[0].strip()):
                continue
            if len(row) != len(header):
                raise InputError(path, f"{len(row)} field(s); expected {len(header)} as in the header "
                                 f"({','.join(header)})", reader.line_num)
            yield reader.line_num, dict(zip(header, row))
    except csv.Error as e:
        raise InputError(path, f"not valid CSV: {e}", reader.line_num) from None


#: a number in a CSV field: ASCII decimal with an optional exponent, or a non-finite spelling
#: (refused below with its own message)
_DECIMAL = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf|infinity|nan)", re.IGNORECASE | re.ASCII)


def csv_number(path, line, row, col, lo=None, hi=None, unit=""):
    """A finite number from a CSV field, optionally within [lo, hi] (its unit named in the error)."""
    text = row[col].strip()
    # ASCII decimal only: Python's float also takes "１２" (full-width digits) and "1_000"
    if not _DECIMAL.fullmatch(text):
        raise InputError(path, f"{col} = {_short(text)} is not a number (expected ASCII decimal digits, "
                         "e.g. -12.5 or 1.2e-3)", line)
    v = float(text)
    if not math.isfinite(v):
        raise InputError(path, f"{col} = {_short(text)}: expected a finite number", line)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InputError(path, f"{col} = {v!r}: expected a number{_range_text(lo, hi, unit)}", line)
    return v


def unique_id(path, line, row, col, first_line, what="photograph"):
    """The id in column ``col`` of a CSV row: non-empty and not seen before in the file.

    ``first_line`` (id → line) is updated; a repeat names the line it first appeared on.
    """
    v = row[col].strip()
    if not v:
        raise InputError(path, f"empty {col}", line)
    if v in first_line:
        raise InputError(path, f"{what} {v!r} appears again (first on line {first_line[v]})", line)
    first_line[v] = line
    return v
