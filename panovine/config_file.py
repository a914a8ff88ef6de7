"""The one reader of the project's YAML files (robot model, robot config, physics, scenes): typed values
out of a mapping, and errors that name the file, the line and the key path:

    robot.yaml:42: joints[3].limits_deg.max: 60 deg is outside the range of encoder_to_degrees (-57..57 deg)

    document = read_yaml(path)                 # duplicate keys are refused here, each with its line
    top = document.fields()                    # Fields: one mapping being read
    length = top.sub("body").number("length", minimum=0.1)
    top.finish()                               # keys nobody read are misspellings: refused
    document.close()

`Fields` remembers which keys were read, so `finish()` names every key nobody asked for (a typo must not
silently fall back to a default). Lines come from the YAML nodes: a value's error names the line of its
key, a list item's the line of the item, a missing key the line of the mapping that lacks it. Data that
did not come from a file (a store's metadata, a test's dict) reads the same, without line numbers.

To report every problem at once (the basis of a `config check`), open the document with
`collect=True` and read independent items inside `document.each(items, parse)` or `with
document.item():`: a failing item is recorded and reading goes on with the next; `close()` then raises
one `ConfigErrors` listing them all in file order. Without `collect` the first problem is raised at once.
"""

from __future__ import annotations

import contextlib
import math
import re
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, TypeVar

import numpy as np
import yaml

from panovine.errors import UserError

T = TypeVar("T")
_REQUIRED = object()


class ConfigError(UserError, ValueError):
    """A YAML file (or mapping) that does not say what it should. `str()` is one line:
    `source:line: key: message`, each part present when known."""

    def __init__(self, message: str, *, source: str | None = None, line: int | None = None, key: str | None = None):
        self.message, self.source, self.line, self.key = message, source, line, key
        where = ""
        if source is not None:
            where = f"{source}:{line}: " if line is not None else f"{source}: "
        super().__init__(f"{where}{key}: {message}" if key else f"{where}{message}")


class ConfigErrors(ConfigError):
    """Every problem found in one document (`problems`, in file order); `str()` puts one on each line."""

    def __init__(self, problems: list[ConfigError]):
        self.problems = sorted(problems, key=lambda p: (p.line is None, p.line or 0))
        first = self.problems[0]
        super().__init__(first.message, source=first.source, line=first.line, key=first.key)
        self.args = ("\n".join(str(p) for p in self.problems),)

    def __str__(self) -> str:
        return self.args[0]


# --- loading with line numbers ------------------------------------------------------------------------


class _Mapping(dict):
    """A YAML mapping that knows its line and the line of each key (1-based)."""

    line: int | None = None
    key_lines: dict


class _Sequence(list):
    """A YAML sequence that knows its line and the line of each item."""

    line: int | None = None
    item_lines: list


class _LineLoader(yaml.SafeLoader):
    """yaml.SafeLoader that keeps line numbers and records duplicate keys (merge keys, `<<: *anchor`, may
    still be overridden: that is what they are for), and reads floats as YAML 1.2 does: PyYAML follows
    YAML 1.1, whose float needs a dot, so `1e-1` or `2E5` would silently be strings."""

    def __init__(self, stream):
        super().__init__(stream)
        self.duplicates: list[tuple[Any, int, int]] = []  # (key, first line, repeated line)

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            if key in seen:
                self.duplicates.append((key, seen[key], line))
            else:
                seen[key] = line
        return super().construct_mapping(node, deep=deep)


def _construct_map(loader: _LineLoader, node):
    data = _Mapping()
    data.line = node.start_mark.line + 1
    yield data
    data.update(loader.construct_mapping(node))  # flattens merge keys into node.value first
    data.key_lines = {}
    for key_node, _ in node.value:  # after the merge: later pairs override, as in the dict
        data.key_lines[loader.construct_object(key_node, deep=True)] = key_node.start_mark.line + 1


def _construct_seq(loader: _LineLoader, node):
    data = _Sequence()
    data.line = node.start_mark.line + 1
    data.item_lines = [item.start_mark.line + 1 for item in node.value]
    yield data
    data.extend(loader.construct_sequence(node))


_LineLoader.add_constructor("tag:yaml.org,2002:map", _construct_map)
_LineLoader.add_constructor("tag:yaml.org,2002:seq", _construct_seq)
# YAML 1.2's exponent floats without a dot (1e-1, 2E5, -3e+2); those with one are YAML 1.1 floats already.
_LineLoader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$"),
                                  list("-+0123456789"))


def plain(data: Any) -> Any:
    """The same data as plain dicts and lists (for dumping, JSON, comparing)."""
    if isinstance(data, dict):
        return {k: plain(v) for k, v in data.items()}
    if isinstance(data, list):
        return [plain(v) for v in data]
    return data


class Document:
    """One YAML document being read: its data, where it came from, and the problems found in it."""

    def __init__(self, data: Any, source: str | None = None, *, collect: bool = False):
        self.data, self.source, self.collect = data, source, collect
        self.problems: list[ConfigError] = []

    def fields(self, what: str = "top level") -> "Fields":
        return Fields(self.data, "", self, what=what)

    def error(self, message: str, *, line: int | None = None, key: str | None = None) -> ConfigError:
        return ConfigError(message, source=self.source, line=line, key=key)

    def report(self, problem: ConfigError) -> None:
        """Record a problem (collecting) or raise it."""
        if not self.collect:
            raise problem
        self.problems.append(problem)

    @contextlib.contextmanager
    def item(self) -> Iterator[None]:
        """Read one independent item: when collecting, a problem in it is recorded and reading goes on."""
        try:
            yield
        except ConfigErrors as errors:
            for problem in errors.problems:
                self.report(problem)
        except ConfigError as problem:
            self.report(problem)

    def each(self, items: Iterable[T], parse: Callable[[T], Any]) -> list:
        """parse(item) for every item; when collecting, the items that fail are recorded and left out."""
        out = []
        for item in items:
            with self.item():
                out.append(parse(item))
        return out

    def close(self) -> None:
        """Raise every problem recorded (ConfigErrors), if there is any."""
        if self.problems:
            problems, self.problems = self.problems, []
            raise ConfigErrors(problems)


def read_yaml(path: str | Path, *, collect: bool = False, name: str | None = None) -> Document:
    """Parse a YAML file (errors name `name`, default the path). Duplicate keys are problems, each with
    both lines; a file that is not YAML at all, or cannot be read, raises at once."""
    path = Path(path)
    source = name or str(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ConfigError(f"cannot read ({err.strerror or err})", source=source) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw.count(b"\n", 0, err.start) + 1
        raise ConfigError(f"not UTF-8 text (byte 0x{raw[err.start]:02X} at offset {err.start}): save it as UTF-8",
                          source=source, line=line) from None
    return parse_yaml(text, source, collect=collect)


def yaml_value(text: str, source: str) -> Any:
    """One value written in YAML (a command line's `--set key=VALUE`), read as the files are read."""
    document = parse_yaml(text, source)
    return plain(document.data)


def parse_yaml(text: str, source: str, *, collect: bool = False) -> Document:
    loader = _LineLoader(text)
    try:
        data = loader.get_single_data()
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        problem = getattr(err, "problem", None) or str(err)
        raise ConfigError(f"not valid YAML ({problem})", source=source,
                          line=None if mark is None else mark.line + 1) from None
    finally:
        loader.dispose()
    document = Document(data, source, collect=collect)
    for key, first, again in loader.duplicates:
        document.report(document.error(f"duplicate key {key!r} (first at line {first})", line=again))
    return document


# --- reading typed values ---------------------------------------------------------------------------


def describe(value: Any) -> str:
    """A value as an error message shows it: its type and repr, or `nothing`."""
    return "nothing" if value is None else f"{type(value).__name__} {value!r}"


class Fields:
    """One mapping being read. Every accessor names the key path and line in its errors."""

    def __init__(self, data: Any, path: str, document: Document, *, line: int | None = None, what: str = "mapping"):
        self.document = document
        self.path = path
        self.line = getattr(data, "line", None) if line is None else line
        if not isinstance(data, dict):
            raise self._error(None, f"expected a mapping of keys, got {describe(data)}", self.line, label=path or what)
        self.data = data
        self._read: set[str] = set()

    @property
    def source(self) -> str | None:
        return self.document.source

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def line_of(self, name: str) -> int | None:
        return getattr(self.data, "key_lines", {}).get(name, self.line)

    def _error(self, name: str | None, message: str, line: int | None, label: str | None = None) -> ConfigError:
        key = label if label is not None else (self.key(name) if name is not None else self.path or None)
        return self.document.error(message, line=line, key=key)

    def error(self, name: str | None, message: str) -> ConfigError:
        """A problem with key `name` of this mapping (None: the mapping itself)."""
        return self._error(name, message, self.line_of(name) if name is not None else self.line)

    def keys(self) -> list:
        return list(self.data)

    def has(self, name: str) -> bool:
        return name in self.data

    def _absent(self, name: str, default: Any) -> bool:
        """Key `name` is not there and has a default (returned as it is, unchecked)."""
        if name in self.data or default is _REQUIRED:
            return False
        self._read.add(name)
        return True

    def raw(self, name: str, default: Any = _REQUIRED) -> Any:
        self._read.add(name)
        if name in self.data:
            return self.data[name]
        if default is _REQUIRED:
            raise self._error(name, "missing", self.line)
        return default

    def number(self, name: str, default: Any = _REQUIRED, *, minimum: float | None = None,
               above: float | None = None, maximum: float | None = None) -> float:
        if self._absent(name, default):
            return default
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.error(name, f"expected a finite number, got {describe(value)}")
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be at least {minimum:g}, got {value:g}")
        if above is not None and value <= above:
            raise self.error(name, f"must be greater than {above:g}, got {value:g}")
        if maximum is not None and value > maximum:
            raise self.error(name, f"must be at most {maximum:g}, got {value:g}")
        return float(value)

    def integer(self, name: str, default: Any = _REQUIRED, *, choices: tuple[int, ...] | None = None,
                minimum: int | None = None, maximum: int | None = None) -> int:
        if self._absent(name, default):
            return default
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"expected an integer, got {describe(value)}")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(map(str, choices))}, got {value}")
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise self.error(name, f"must be in {minimum}..{maximum}, got {value}")
        return value

    def text(self, name: str, default: Any = _REQUIRED, *, choices: Iterable[str] | None = None) -> str:
        if self._absent(name, default):
            return default
        value = self.raw(name)
        if not isinstance(value, str) or not value.strip():
            raise self.error(name, f"expected a non-empty string, got {describe(value)}")
        if choices is not None and value not in choices:
            raise self.error(name, f"unknown value {value!r} (one of: {', '.join(choices)})")
        return value

    def vector(self, name: str, length: int, default: Any = _REQUIRED) -> np.ndarray:
        value = self.raw(name, default)
        if (not isinstance(value, (list, tuple)) or len(value) != length
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
            raise self.error(name, f"expected a list of {length} numbers, got {plain(value)!r}")
        return np.asarray(value, dtype=float)

    def sub(self, name: str, default: Any = _REQUIRED) -> "Fields":
        """The mapping under key `name`."""
        return Fields(self.raw(name, default), self.key(name), self.document, line=self.line_of(name))

    def items(self, name: str, count: int | None = None) -> list:
        value = self.raw(name)
        if not isinstance(value, list):
            raise self.error(name, f"expected a list, got {type(value).__name__}")
        if count is not None and len(value) != count:
            raise self.error(name, f"expected {count} entries, got {len(value)}")
        return value

    def sub_items(self, name: str, count: int | None = None) -> list["Fields"]:
        """The mappings listed under key `name`."""
        items = self.items(name, count)
        lines = getattr(items, "item_lines", [self.line_of(name)] * len(items))
        return [Fields(item, f"{self.key(name)}[{i}]", self.document, line=line)
                for i, (item, line) in enumerate(zip(items, lines))]

    def item_error(self, name: str, index: int, message: str) -> ConfigError:
        """A problem with entry `index` of the list under key `name`."""
        items = self.data.get(name)
        lines = getattr(items, "item_lines", None)
        line = lines[index] if lines is not None and index < len(lines) else self.line_of(name)
        return self._error(None, message, line, label=f"{self.key(name)}[{index}]")

    def finish(self) -> None:
        """Refuse every key nobody read (each is reported; the first raises unless the document collects)."""
        unknown = [k for k in self.data if k not in self._read]
        expected = ", ".join(sorted(self._read))
        for name in unknown:
            self.document.report(self.error(str(name), f"unknown key (expected one of: {expected})"))
