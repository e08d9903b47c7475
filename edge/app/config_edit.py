"""Write measured values into a TOML configuration file, keeping the rest of the text.

Only what a guided step measures is changed: each value is replaced where its key stands
in its table (`[tools.depth]` `calibration = ...`), added at the end of the table when
the key is missing, or the table is appended when the file has none. Comments, order and
every other line stay as the grower wrote them. The result is parsed again and must hold
exactly the values written, or ConfigEditError says which table to edit by hand (a file
that writes the table inline or with dotted keys cannot be edited line by line).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

TomlValue = bool | int | float | str | Sequence[Any]
TablePath = tuple[str, ...]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
_HEADER = re.compile(r"^\s*\[(?!\[)(?P<path>[^\]]*)\]\s*(#.*)?$")
_ARRAY_HEADER = re.compile(r"^\s*\[\[")


class ConfigEditError(ValueError):
    """The file could not be edited as asked (the message names the table and values)."""


def toml_value(value: TomlValue) -> str:
    """`value` as TOML text: booleans, integers, floats (always with a point), strings
    and (nested) arrays of these."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigEditError(f"cannot write {value!r} into the configuration")
        text = repr(value)
        return text if any(c in text for c in ".eE") else text + ".0"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, Sequence):
        return "[" + ", ".join(toml_value(item) for item in value) + "]"
    raise ConfigEditError(f"cannot write a {type(value).__name__} into the configuration")


def table_header(path: TablePath) -> str:
    """`[a.b."c d"]` for ("a", "b", "c d")."""
    return "[" + ".".join(p if _BARE_KEY.match(p) else json.dumps(p) for p in path) + "]"


def _split_key_path(text: str) -> TablePath | None:
    parts: list[str] = []
    rest = text.strip()
    while rest:
        if rest[0] in "\"'":
            end = rest.find(rest[0], 1)
            if end < 0:
                return None
            parts.append(rest[1:end])
            rest = rest[end + 1:].lstrip()
        else:
            match = re.match(r"[A-Za-z0-9_-]+", rest)
            if match is None:
                return None
            parts.append(match.group(0))
            rest = rest[match.end():].lstrip()
        if rest.startswith("."):
            rest = rest[1:].lstrip()
        elif rest:
            return None
    return tuple(parts)


def _bracket_depth(line: str) -> int:
    """Net [ / { opened on `line`, outside strings and comments."""
    depth, quote = 0, ""
    i = 0
    while i < len(line):
        ch = line[i]
        if quote:
            if ch == "\\" and quote == '"':
                i += 1
            elif ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            break
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        i += 1
    return depth


def _table_span(lines: list[str], path: TablePath) -> tuple[int, int] | None:
    """(header line, end line exclusive) of table `path`, or None."""
    start = None
    for number, line in enumerate(lines):
        header = _HEADER.match(line)
        is_header = header is not None or _ARRAY_HEADER.match(line) is not None
        if start is not None and is_header:
            return start, number
        if header is not None and _split_key_path(header.group("path")) == path:
            start = number
    return None if start is None else (start, len(lines))


def _key_span(lines: list[str], start: int, end: int, key: str) -> tuple[int, int] | None:
    """(first line, end line exclusive) of `key = value` inside lines[start:end]."""
    pattern = re.compile(r"^\s*(?:" + re.escape(key) + "|\"" + re.escape(key) + "\")\\s*=")
    for number in range(start, end):
        if pattern.match(lines[number]):
            depth = _bracket_depth(lines[number])
            last = number
            while depth > 0 and last + 1 < end:
                last += 1
                depth += _bracket_depth(lines[last])
            return number, last + 1
    return None


def _inline_span(text: str, lines: list[str], path: TablePath
                 ) -> tuple[int, int, dict[str, Any]] | None:
    """Where `path` is an inline table (`slot = { ... }` in its parent's table): (first
    line, end line exclusive, its values), or None."""
    if len(path) < 2:
        return None
    parent = _table_span(lines, path[:-1])
    if parent is None:
        return None
    found = _key_span(lines, parent[0] + 1, parent[1], path[-1])
    current = _lookup(tomllib.loads(text), path)
    if found is None or not isinstance(current, dict):
        return None
    if not lines[found[0]].split("=", 1)[1].lstrip().startswith("{"):
        return None
    return found[0], found[1], current


def _with_comment(assignment: str, old_line: str) -> str:
    """`assignment` with the comment that ended `old_line` (outside strings), at the same
    column where it fits."""
    quote = ""
    for column, ch in enumerate(old_line):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            comment = old_line[column:].rstrip()
            if len(assignment) < column:
                return assignment.ljust(column) + comment
            return f"{assignment}  {comment}"
    return assignment


def _lookup(doc: Mapping[str, Any], path: TablePath) -> Any:
    node: Any = doc
    for part in path:
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _same(found: Any, wanted: Any) -> bool:
    if isinstance(wanted, bool) or isinstance(found, bool):
        return found is wanted
    if isinstance(wanted, int | float) and isinstance(found, int | float):
        return math.isclose(float(found), float(wanted), rel_tol=1e-12, abs_tol=1e-12)
    if isinstance(wanted, Sequence) and not isinstance(wanted, str):
        return (isinstance(found, list) and len(found) == len(wanted)
                and all(_same(f, w) for f, w in zip(found, wanted, strict=True)))
    return bool(found == wanted)


def set_values(text: str, path: TablePath, values: Mapping[str, TomlValue]) -> str:
    """`text` with every key of `values` set in table `path` (ConfigEditError when the
    edited text does not read back with those values)."""
    lines = text.splitlines()
    span = _table_span(lines, path)
    inline = _inline_span(text, lines, path) if span is None else None
    if inline is not None:
        first, last, current = inline
        merged = {**current, **values}
        body = ", ".join(f"{key} = {toml_value(value)}" for key, value in merged.items())
        lines[first:last] = [_with_comment(f"{path[-1]} = {{ {body} }}", lines[last - 1])]
    elif span is None:
        # a new table goes after its parent table's lines, else at the end of the file
        parent = _table_span(lines, path[:-1]) if len(path) > 1 else None
        at = parent[1] if parent is not None else len(lines)
        while at > 0 and not lines[at - 1].strip():
            at -= 1
        table = [table_header(path),
                 *(f"{key} = {toml_value(value)}" for key, value in values.items())]
        after = [""] if at < len(lines) and lines[at].strip() else []
        lines[at:at] = (["", *table] if at else table) + after
    else:
        start, end = span
        for key, value in values.items():
            assignment = f"{key} = {toml_value(value)}"
            found = _key_span(lines, start + 1, end, key)
            if found is not None:
                first, last = found
                lines[first:last] = [_with_comment(assignment, lines[last - 1])]
                end -= last - first - 1
            else:
                at = end
                while at > start + 1 and (not lines[at - 1].strip()
                                          or lines[at - 1].lstrip().startswith("#")):
                    at -= 1
                lines.insert(at, assignment)
                end += 1
    edited = "\n".join(lines) + "\n"
    shown = ", ".join(f"{key} = {toml_value(value)}" for key, value in values.items())
    try:
        doc = tomllib.loads(edited)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigEditError(f"cannot write {table_header(path)} into the file ({exc}): "
                              f"set {shown} there by hand") from None
    table = _lookup(doc, path)
    if not isinstance(table, Mapping) or not all(
            _same(table.get(key), value) for key, value in values.items()):
        raise ConfigEditError(f"the file defines {table_header(path)} in a way this edit "
                              f"cannot follow (inline or dotted keys): set {shown} there "
                              "by hand")
    return edited


def has_path(text: str, path: TablePath) -> bool:
    """Whether the TOML `text` defines anything at `path` (a table or a key)."""
    return _lookup(tomllib.loads(text), path) is not None
