"""Reading untrusted YAML and JSON with bounded size, depth and alias expansion, no duplicate keys.

A manifest (or a joint map) is data someone else may have written. :func:`load_data` refuses, with
one line naming the file and line:

* a file larger than the ``MAX_MANIFEST_BYTES`` limit, or one that is not a regular file;
* nesting deeper than ``MAX_MANIFEST_DEPTH`` (a deep ``[[[[...]]]]`` would exhaust Python's stack);
* more than ``MAX_MANIFEST_ALIASES`` YAML alias uses, or more than ``MAX_MANIFEST_NODES`` nodes once
  aliases are expanded (the "billion laughs": a few lines whose expansion never ends);
* a key given twice in one mapping (YAML and JSON would silently keep the last one).

YAML is read with PyYAML's safe loader (no Python objects), whose composer this module bounds.
The limits are those of :mod:`charanim_usd.limits`.
"""

from __future__ import annotations

import json
from pathlib import Path

from charanim_usd.errors import CharanimError
from charanim_usd.io.guard import check_input_file
from charanim_usd.limits import (
    MAX_MANIFEST_ALIASES,
    MAX_MANIFEST_BYTES,
    MAX_MANIFEST_DEPTH,
    MAX_MANIFEST_NODES,
    limit,
)

__all__ = ["load_data", "loads_yaml", "loads_json", "read_text"]


def read_text(path, error=CharanimError, what: str = "file") -> str:
    """A regular file's UTF-8 text, refused past the ``MAX_MANIFEST_BYTES`` limit."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: cannot read the {what}: no such file")
    try:
        check_input_file(path, what)
    except CharanimError as exc:
        raise error(str(exc)) from None
    top = int(limit(MAX_MANIFEST_BYTES))
    size = path.stat().st_size
    if size > top:
        raise error(f"{path}: {size} bytes is more than the limit of {top} (CHARANIM_{MAX_MANIFEST_BYTES})")
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read the {what}: {exc}") from None


def _yaml_loader(name: str, error):
    import yaml

    max_depth = int(limit(MAX_MANIFEST_DEPTH))
    max_aliases = int(limit(MAX_MANIFEST_ALIASES))
    max_nodes = int(limit(MAX_MANIFEST_NODES))

    class BoundedLoader(yaml.SafeLoader):
        """SafeLoader whose composer counts depth, alias uses and expanded nodes."""

        def __init__(self, stream):
            super().__init__(stream)
            self._depth = 0
            self._aliases = 0
            self._sizes: dict = {}

        def _fail(self, mark, message):
            line = f":{mark.line + 1}" if mark is not None else ""
            raise error(f"{name}{line}: {message}")

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                self._aliases += 1
                if self._aliases > max_aliases:
                    self._fail(self.peek_event().start_mark, f"more than {max_aliases} YAML aliases")
            self._depth += 1
            if self._depth > max_depth:
                self._fail(self.peek_event().start_mark, f"nested more than {max_depth} levels deep")
            node = super().compose_node(parent, index)
            self._depth -= 1
            size = self._sizes.get(id(node))
            if size is None:
                if isinstance(node, yaml.MappingNode):
                    children = [n for pair in node.value for n in pair]
                elif isinstance(node, yaml.SequenceNode):
                    children = node.value
                else:
                    children = []
                size = 1 + sum(self._sizes.get(id(c), 1) for c in children)
                self._sizes[id(node)] = size  # the tree keeps every node alive: ids stay unique
            if size > max_nodes:
                self._fail(node.start_mark, f"more than {max_nodes} values once YAML aliases are expanded")
            return node

        def construct_mapping(self, node, deep=False):
            seen = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    hash(key)
                except TypeError:
                    self._fail(key_node.start_mark, "a mapping key must be a plain value")
                if key in seen:
                    self._fail(
                        key_node.start_mark, f"duplicate key {str(key)[:40]!r} (also line {seen[key]})"
                    )
                seen[key] = key_node.start_mark.line + 1
            return super().construct_mapping(node, deep=deep)

    return BoundedLoader


def loads_yaml(text: str, name: str = "<yaml>", error=CharanimError):
    """Parse YAML text within the limits (see the module's docstring); ``name`` names it in messages."""
    import yaml

    loader = None
    try:
        loader = _yaml_loader(name, error)(text)
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise error(f"{name}{line}: not valid YAML: {problem}") from None
    except RecursionError:
        raise error(f"{name}: nested too deeply") from None
    except ValueError as exc:  # a number beyond Python's digits limit, a bad !!binary or timestamp
        raise error(f"{name}: not valid YAML: {str(exc).split(';')[0][:120]}") from None
    finally:
        if loader is not None:
            loader.dispose()


def _check_tree(data, name: str, error) -> None:
    """Depth and size of parsed JSON, walked without recursion."""
    max_depth = int(limit(MAX_MANIFEST_DEPTH))
    max_nodes = int(limit(MAX_MANIFEST_NODES))
    stack = [(data, 1)]
    count = 0
    while stack:
        value, depth = stack.pop()
        count += 1
        if depth > max_depth:
            raise error(f"{name}: nested more than {max_depth} levels deep")
        if count > max_nodes:
            raise error(f"{name}: more than {max_nodes} values")
        if isinstance(value, dict):
            stack.extend((v, depth + 1) for v in value.values())
        elif isinstance(value, list):
            stack.extend((v, depth + 1) for v in value)


def loads_json(text: str, name: str = "<json>", error=CharanimError):
    """Parse JSON text within the limits, refusing duplicate keys."""

    def pairs(items):
        out = {}
        for key, value in items:
            if key in out:
                raise error(f"{name}: duplicate key {key[:40]!r}")
            out[key] = value
        return out

    try:
        data = json.loads(text, object_pairs_hook=pairs)
    except json.JSONDecodeError as exc:
        raise error(f"{name}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    except RecursionError:
        raise error(f"{name}: nested too deeply") from None
    except ValueError as exc:  # a number beyond Python's digits limit
        raise error(f"{name}: not valid JSON: {str(exc).split(';')[0][:120]}") from None
    _check_tree(data, name, error)
    return data


def load_data(path, error=CharanimError, what: str = "file"):
    """Read a ``.json`` file as JSON, anything else as YAML, within the limits.

    Raises
    ------
    error
        Unreadable, too big, too deep, an alias bomb, a duplicate key or a syntax error; the message
        names the file (and line).
    """
    path = Path(path)
    text = read_text(path, error, what)
    if path.suffix.lower() == ".json":
        return loads_json(text, str(path), error)
    return loads_yaml(text, str(path), error)
