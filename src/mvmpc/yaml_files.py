"""Reading the user's YAML files (scenarios, control configurations, sweep specifications).

One safe loader for every YAML input: YAML 1.2 numbers (``1e3`` is a float, not a string),
duplicate keys refused, and every failure (unreadable file, not UTF-8, malformed YAML, nesting too
deep) turned into the caller's own error type with a message that names the file.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

__all__ = ["parse_yaml", "read_yaml_file"]

#: Builds the caller's error from a message and the file's label.
ErrorFactory = Callable[[str, str], Exception]


class _Loader(yaml.SafeLoader):
    """Safe YAML loader that reads ``1e3`` as a number (YAML 1.2) and refuses duplicate keys."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _construct_mapping(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> dict:
    loader.flatten_mapping(node)
    out: dict = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None, None, "a mapping key must be a plain value", key_node.start_mark
            ) from None
        if key in out:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        out[key] = loader.construct_object(value_node, deep=deep)
    return out


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def parse_yaml(text: str, label: str, error: ErrorFactory) -> Any:
    """Parse YAML ``text`` safely.

    Parameters
    ----------
    text : str
    label : str
        How messages name the source (usually the file path).
    error : callable ``(message, label) -> Exception``
        The caller's error type, raised for malformed YAML.
    """
    try:
        return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise error(f"{label}: malformed YAML{where}: {problem}", label) from None
    except RecursionError:
        raise error(f"{label}: malformed YAML: nested too deeply", label) from None


def read_yaml_file(path: str | os.PathLike[str], what: str,
                   error: ErrorFactory) -> tuple[Any, bytes]:
    """Read and parse a YAML file.

    Parameters
    ----------
    path : path-like
    what : str
        What the file is, for messages (``"scenario file"``, ``"sweep file"``...).
    error : callable ``(message, label) -> Exception``
        The caller's error type.

    Returns
    -------
    data : object
        The parsed content (not validated).
    raw : bytes
        The file's bytes (for a sha256 in provenance records).
    """
    label = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise error(f"{label}: cannot read the {what}: {reason}", label) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{label}: not UTF-8 text (byte {exc.start})", label) from None
    return parse_yaml(text, label, error), raw
