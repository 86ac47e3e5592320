"""YAML as plain data for configs: PyYAML's ``SafeLoader`` (no tags that build objects) that
also refuses a key given twice, keys that are not names, and aliases that expand past
:data:`MAX_NODES` values or hold themselves."""

from __future__ import annotations

from typing import Any

import yaml


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping (YAML would keep the
    last silently) and keys that are not names."""


def _mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    loader.flatten_mapping(node)
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if not isinstance(key, str):
            raise yaml.constructor.ConstructorError(
                None, None, f"key {key!r} is not a name", key_node.start_mark
            )
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"key {key!r} given twice (first at line {seen[key] + 1})",
                key_node.start_mark,
            )
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)

MAX_NODES = 100_000  # a config's values, counted with every alias expanded


def _expanded_size(root: yaml.Node) -> int:
    """The number of values the document holds with its aliases expanded (each alias is
    the node it names again: nine nested levels of ten are 10⁹ values in 2 KB), counted
    once per node; ConstructorError past :data:`MAX_NODES` or for a node inside itself."""
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(node: yaml.Node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise yaml.constructor.ConstructorError(
                None, None, "an alias refers to a value that holds it", node.start_mark
            )
        active.add(key)
        total = 1
        if isinstance(node, yaml.SequenceNode):
            total += sum(size(item) for item in node.value)
        elif isinstance(node, yaml.MappingNode):
            total += sum(size(k) + size(v) for k, v in node.value)
        active.discard(key)
        if total > MAX_NODES:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"more than {MAX_NODES:,} values once its aliases are expanded",
                node.start_mark,
            )
        sizes[key] = total
        return total

    return size(root)


def _single_data(loader: _StrictLoader) -> Any:
    node = loader.get_single_node()
    if node is None:
        return None
    _expanded_size(node)  # before anything is built from it
    return loader.construct_document(node)


_StrictLoader.get_single_data = _single_data  # type: ignore[method-assign]


def load_yaml(text: str) -> Any:
    """YAML as plain data (safe: no tags that build objects), duplicate keys refused;
    yaml.YAMLError, or RecursionError for absurdly deep nesting."""
    return yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass: no object tags


def yaml_problem(exc: yaml.YAMLError) -> str:
    """A YAML error as one line: the problem and where (line, column)."""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{problem}{where}"
