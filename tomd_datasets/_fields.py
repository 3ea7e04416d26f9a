"""Typed reading of one JSON object of a record file, every error naming the file and field.

The records we write and read (``tomd_info.json``, ``plan.json``, the shard
reports, the result of ``tomd evaluate``) each have one reader; each reader
takes its fields through a :class:`Fields`, so that a missing or mistyped
field is one :class:`~tomd_datasets.errors.TomdError` of the reader's choice
("FILE: accounting.seq0.kept should be an integer, not 'x'"), never a
``KeyError`` or ``TypeError`` from deep inside a caller.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tomd_datasets.errors import TomdError

__all__ = ["Fields", "load_json_object"]


def _kind(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else type(value).__name__


def load_json_object(
    path: Path, what: str, error: type[TomdError], hint: str = ""
) -> dict[str, Any]:
    """The JSON object in ``path``; ``error`` naming the file when it is absent or not one.

    ``hint`` follows the message of a missing file (what to run to make it).
    """
    try:
        data: object = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise error(f"{path}: no {what}{hint}") from err
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise error(f"{path}: {what} does not parse ({err})") from err
    if not isinstance(data, dict):
        raise error(f"{path}: {what} is not a JSON object")
    return data


@dataclass(frozen=True)
class Fields:
    """One JSON object: ``where`` (the file), ``at`` (its dotted place), ``error`` to raise."""

    data: Mapping[str, Any]
    where: str
    error: type[TomdError]
    at: str = ""

    @staticmethod
    def of(data: object, where: str, error: type[TomdError]) -> Fields:
        """The top-level object of a record file."""
        if not isinstance(data, Mapping):
            raise error(f"{where}: not a JSON object")
        return Fields(data, where, error)

    def _name(self, key: str) -> str:
        return f"{self.at}.{key}" if self.at else key

    def fail(self, key: str, why: str) -> TomdError:
        """The error for field ``key``: ``FILE: PLACE.KEY WHY``."""
        return self.error(f"{self.where}: {self._name(key)} {why}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str) -> Any:
        """The field as it is (an open JSON shape); missing is an error."""
        if key not in self.data:
            raise self.fail(key, "is missing")
        return self.data[key]

    def _typed(self, key: str, kinds: tuple[type, ...], name: str) -> Any:
        value = self.raw(key)
        if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
            raise self.fail(key, f"should be {name}, not {_kind(value)}")
        return value

    def text(self, key: str) -> str:
        return str(self._typed(key, (str,), "a string"))

    def opt_text(self, key: str) -> str | None:
        """A string or null; a missing key reads as null."""
        if self.data.get(key) is None:
            return None
        return self.text(key)

    def integer(self, key: str) -> int:
        return int(self._typed(key, (int,), "an integer"))

    def opt_integer(self, key: str) -> int | None:
        if self.data.get(key) is None:
            return None
        return self.integer(key)

    def number(self, key: str) -> float:
        return float(self._typed(key, (int, float), "a number"))

    def opt_number(self, key: str) -> float | None:
        if self.data.get(key) is None:
            return None
        return self.number(key)

    def flag(self, key: str) -> bool:
        return bool(self._typed(key, (bool,), "true or false"))

    def obj(self, key: str) -> Fields:
        value = self._typed(key, (dict,), "an object")
        return Fields(value, self.where, self.error, self._name(key))

    def opt_obj(self, key: str) -> Fields | None:
        if self.data.get(key) is None:
            return None
        return self.obj(key)

    def objects(self, key: str) -> list[Fields]:
        """A list of objects."""
        items = self._typed(key, (list,), "a list")
        out = []
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise self.fail(f"{key}[{i}]", f"should be an object, not {_kind(item)}")
            out.append(Fields(item, self.where, self.error, f"{self._name(key)}[{i}]"))
        return out

    def entries(self) -> list[tuple[str, Fields]]:
        """This object's values, each an object, by key (in file order)."""
        out = []
        for k, v in self.data.items():
            if not isinstance(v, dict):
                raise self.fail(str(k), f"should be an object, not {_kind(v)}")
            out.append((str(k), Fields(v, self.where, self.error, self._name(str(k)))))
        return out

    def texts(self, key: str) -> tuple[str, ...]:
        items = self._typed(key, (list,), "a list")
        if not all(isinstance(v, str) for v in items):
            raise self.fail(key, "should be a list of strings")
        return tuple(items)

    def integers(self, key: str) -> tuple[int, ...]:
        items = self._typed(key, (list,), "a list")
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in items):
            raise self.fail(key, "should be a list of integers")
        return tuple(items)

    def counts(self, key: str) -> dict[str, int]:
        """An object of integers (a tally)."""
        value = self._typed(key, (dict,), "an object")
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in value.values()):
            raise self.fail(key, "should map names to integers")
        return {str(k): int(v) for k, v in value.items()}

    def labels(self, key: str) -> dict[str, str]:
        """An object of strings."""
        value = self._typed(key, (dict,), "an object")
        if not all(isinstance(v, str) for v in value.values()):
            raise self.fail(key, "should map names to strings")
        return {str(k): str(v) for k, v in value.items()}

    def open(self, key: str) -> dict[str, Any]:
        """An object whose shape stays open (settings, a metric definition)."""
        return dict(self._typed(key, (dict,), "an object"))
