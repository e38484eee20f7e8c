"""YAML for manifests and shader presets: PyYAML's safe loader, but a key written twice in one
mapping is an error. YAML requires keys to be unique; PyYAML keeps the last value silently, so
`seed: 0` followed further down by `seed: 5` would build another dataset than the reader sees.
Keys brought in by a merge (``<<: *anchor``) may still be overridden by keys written beside it.
"""

from __future__ import annotations

from typing import Any

import yaml

MERGE_TAG = "tag:yaml.org,2002:merge"


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A mapping names the same key twice; ``problem_mark`` is the second one."""


class _StrictLoader(yaml.SafeLoader):
    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            first: dict[Any, yaml.Node] = {}
            for key_node, _ in node.value:
                if key_node.tag == MERGE_TAG:
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    earlier = first.setdefault(key, key_node)
                except TypeError:  # an unhashable key: the base constructor reports it
                    continue
                if earlier is not key_node:
                    raise DuplicateKeyError(
                        None, None, f"duplicate key {key!r} (first at line {earlier.start_mark.line + 1})",
                        key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` that refuses duplicate keys (DuplicateKeyError, a yaml.YAMLError)."""
    return yaml.load(text, Loader=_StrictLoader)
