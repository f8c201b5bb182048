"""The configuration's schema, one source for its defaults, its checks' key sets and its
reference: each setting is a dataclass field made with ``setting``, carrying its meaning and
unit beside its default. ``keys`` is what a table accepts; ``reference`` is the Markdown the
README's configuration reference is (a test holds the two equal).

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Demo:
...     speed: float = setting(2.0, "how fast", "mm/s")
>>> sorted(keys(Demo)), Demo().speed
(['speed'], 2.0)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

T = TypeVar("T")

_TOML_TYPES = {"str": "string", "int": "integer", "float": "number", "bool": "boolean"}


def setting(default: Any = dataclasses.MISSING, doc: str = "", unit: str = "", *,
            factory: Callable[[], Any] | None = None, shown: str | None = None) -> Any:  # fmt: skip
    """A documented config field: its default (or ``factory``), what it means, its unit;
    ``shown``: the default as the reference prints it, where the value itself would mislead."""
    meta = {"doc": doc, "unit": unit, "shown": shown}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def settings_of(axis: Any, cls: type[T]) -> T:
    """An axis config's profile settings of type ``cls`` (its defaults, at the axis's node
    id, where it has none: an axis built in code rather than from a config table)."""
    own = axis.settings
    return own if isinstance(own, cls) else cls(node_id=axis.node_id)  # type: ignore[call-arg]


def documented(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.metadata.get("doc")]


def keys(cls: type) -> set[str]:
    """The keys a table of ``cls`` accepts: its documented fields."""
    return {f.name for f in documented(cls)}


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}" if abs(value) < 1e6 or value == 0 else f"{value:.0e}"
    if value is None:
        return "(none)"
    return str(value)


def _type(annotation: Any) -> str:
    text = str(annotation).replace(" | None", "")
    if text.startswith("tuple["):
        inner = text[len("tuple[") : -1].split(",")[0].strip()
        return f"array of {_TOML_TYPES.get(inner, inner)}s"
    return _TOML_TYPES.get(text, "table")


def reference(sections: Iterable[tuple[str, type, str]]) -> str:
    """Markdown: per section (its TOML header, its dataclass, a sentence on it) a table of
    key, type, default, unit and meaning."""
    out = []
    for header, cls, about in sections:
        out += [f"#### `{header}`", "", about, "", "| key | type | default | unit | meaning |",
                "|---|---|---|---|---|"]  # fmt: skip
        example = cls()
        for f in documented(cls):
            shown = f.metadata["shown"]
            default = shown if shown is not None else _toml(getattr(example, f.name))
            out.append(f"| `{f.name}` | {_type(f.type)} | {default} | {f.metadata['unit']} "
                       f"| {f.metadata['doc']} |")  # fmt: skip
        out.append("")
    return "\n".join(out).rstrip() + "\n"
