"""A bounded YAML loader for files a user hands us (scenarios, compose files).

``yaml.safe_load`` builds no objects of its own choosing, but it still takes duplicate keys
silently (the last one wins), recurses once per nesting level (a deeply nested file raises
RecursionError), and expands aliases into shared sub-trees that a consumer walks once per
use (an alias bomb; an alias to its own parent makes a cycle).  :func:`load` refuses all
three, with a :class:`InputError` of one line, within the bounds of flowform/limits.py.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from flowform import limits


class InputError(ValueError):
    """A file that cannot be taken as input; one line, without the file name."""


class _Loader(yaml.SafeLoader):
    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        if self._depth > limits.MAX_NESTING:
            mark = self.peek_event().start_mark
            raise InputError(f"nested deeper than {limits.MAX_NESTING} levels at line {mark.line + 1}")
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # keys merged in (<<) may be overridden
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                raise InputError(f"a mapping key at line {key_node.start_mark.line + 1} is not text "
                                 "or a number") from None
            if key in seen:
                raise InputError(f"duplicate key '{_short(key)}' at line {key_node.start_mark.line + 1} "
                                 f"(first at line {seen[key]})")
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def _short(value: Any) -> str:
    text = str(value).replace("\n", "\\n")
    return text if len(text) <= 60 else text[:57] + "..."


def load(text: str) -> Any:
    """Parse YAML text; raise :class:`InputError` (one line) for anything outside the bounds,
    and ``yaml.YAMLError`` for text that is not YAML."""
    loader = _Loader(text)
    try:
        value = loader.get_single_data()
    except RecursionError:  # nesting inside one scalar or flow collection the depth count missed
        raise InputError(f"nested deeper than {limits.MAX_NESTING} levels") from None
    finally:
        loader.dispose()
    check_size(value)
    return value


def check_size(value: Any) -> None:
    """Refuse a parsed tree with more than MAX_NODES items (every alias use counted anew,
    so a self-referential alias exhausts the count) or nested deeper than MAX_NESTING."""
    budget = limits.MAX_NODES
    stack = [(value, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > limits.MAX_NESTING:
            raise InputError(f"nested deeper than {limits.MAX_NESTING} levels")
        if isinstance(node, dict):
            items = list(node.values())
        elif isinstance(node, list):
            items = node
        else:
            continue
        budget -= len(items)
        if budget < 0:
            raise InputError(f"more than {limits.MAX_NODES} items (aliases count once per use)")
        stack.extend((item, depth + 1) for item in items)


def read_text(path: str | Path) -> str:
    """The UTF-8 text of a user's file, at most MAX_FILE_BYTES; OSError if it cannot be
    read, :class:`InputError` if it is too big, not a regular file, or not UTF-8."""
    path = Path(path)
    if path.is_dir():
        raise InputError("is a directory")
    with open(path, "rb") as stream:
        data = stream.read(limits.MAX_FILE_BYTES + 1)
    if len(data) > limits.MAX_FILE_BYTES:
        raise InputError(f"larger than {limits.MAX_FILE_BYTES // (1024 * 1024)} MiB")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise InputError(f"not UTF-8 text (byte 0x{data[exc.start]:02x} at line {line})") from None
