"""Reading YAML input (scenario and sweep files) within limits, before anything builds on it.

A file is refused, with a one-line :class:`YamlInputError` naming the file and the line, when it is larger than
``max_bytes``, is not UTF-8, nests deeper than ``max_depth``, uses more than ``max_aliases`` aliases, would expand
(every alias counted at the size of what it names) to more than ``max_nodes`` nodes, has a recursive alias, or
repeats a key in one mapping. The limits are checked on libyaml's event stream, before any Python object is made, so
a 1 kB "billion laughs" alias bomb is refused in milliseconds and never expanded; the file is then composed and
constructed by the safe loader (no Python tags). Defaults (:data:`DEFAULT_LIMITS`) are far above what a scenario
needs (a shipped scenario is 2-4 kB, depth 5, no aliases) and far below what costs seconds or memory.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from tfservo.core.inputs import InputFileError, read_regular

_Loader: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when available


class YamlInputError(ValueError):
    """A YAML input refused: unreadable, too large, not UTF-8, not YAML, or over a limit (one line, control
    characters escaped: :func:`tfservo.core.text.one_line`)."""

    def __init__(self, *args: object) -> None:
        from tfservo.core.text import one_line

        super().__init__(*(one_line(a) if isinstance(a, str) else a for a in args))


@dataclass(frozen=True)
class YamlLimits:
    """Limits on one YAML document (see the module's text)."""

    #: file size (bytes); 1 MiB is 250x a shipped scenario and parses in well under a second
    max_bytes: int = 1 << 20
    max_depth: int = 32  #: nesting of mappings and sequences (a scenario nests 5 deep)
    max_aliases: int = 1000  #: alias (``*name``) uses
    #: nodes after expanding every alias (a 1 MiB file without aliases has fewer than ~300,000)
    max_nodes: int = 300_000


DEFAULT_LIMITS = YamlLimits()
_BOOL = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")
_EXP_FLOAT = re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$")

_MERGE = "tag:yaml.org,2002:merge"


class _NoDuplicateLoader(_Loader):  # type: ignore[misc, valid-type]
    """The safe loader, refusing a key repeated in one mapping (YAML says keys are unique; PyYAML keeps the last),
    with YAML 1.2's booleans: only ``true``/``false`` are booleans (``yes``, ``no``, ``on``, ``off`` stay text, so
    a boolean field refuses them and ``country: no`` is not False), and ``1e9`` a float as in YAML 1.2."""

    yaml_implicit_resolvers = {
        first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:bool"]
        for first, resolvers in _Loader.yaml_implicit_resolvers.items()
    }

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[tuple[str, str]] = set()
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != _MERGE:
                k = (key_node.tag, key_node.value)
                if k in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key_node.value!r}", key_node.start_mark
                    )
                seen.add(k)
        return super().construct_mapping(node, deep=deep)


_NoDuplicateLoader.add_implicit_resolver("tag:yaml.org,2002:bool", _BOOL, list("tTfF"))
# YAML 1.2's floats without a dot (``1e9``, ``-2E-3``), which YAML 1.1 reads as text; integers match first
_NoDuplicateLoader.add_implicit_resolver("tag:yaml.org,2002:float", _EXP_FLOAT, list("-+0123456789."))


def _line(ev: Any) -> str:
    mark = getattr(ev, "start_mark", None)
    return f"line {mark.line + 1}: " if mark is not None else ""


def check_events(text: str, limits: YamlLimits = DEFAULT_LIMITS) -> None:
    """Raise YamlInputError (without the file name) if ``text`` exceeds ``limits`` (depth, aliases, expansion).

    One pass over the event stream: each collection counts its expanded size (scalars 1, an alias the size of its
    anchor's node, a collection 1 + its items'), so an alias bomb is stopped at the event that crosses
    ``max_nodes``, before the nodes would exist."""
    sizes: dict[str, int] = {}  # anchor -> expanded node count of its node
    stack: list[list[Any]] = []  # open collections: [expanded count, anchor]
    open_anchors: set[str] = set()
    total = aliases = 0
    for ev in yaml.parse(text, Loader=_Loader):
        if isinstance(ev, yaml.AliasEvent):
            aliases += 1
            if aliases > limits.max_aliases:
                raise YamlInputError(f"{_line(ev)}more than {limits.max_aliases} aliases")
            if ev.anchor in open_anchors:
                raise YamlInputError(f"{_line(ev)}recursive alias *{ev.anchor} (a node that contains itself)")
            n = sizes.get(ev.anchor or "", 1)  # an undefined alias: the composer reports it below
        elif isinstance(ev, yaml.ScalarEvent):
            n = 1
            if ev.anchor is not None:
                sizes[ev.anchor] = 1
        elif isinstance(ev, yaml.CollectionStartEvent):
            if len(stack) >= limits.max_depth:
                raise YamlInputError(f"{_line(ev)}nested deeper than {limits.max_depth} levels")
            stack.append([1, ev.anchor])
            if ev.anchor is not None:
                open_anchors.add(ev.anchor)
            total += 1
            if total > limits.max_nodes:
                raise YamlInputError(f"{_line(ev)}more than {limits.max_nodes} nodes")
            continue
        elif isinstance(ev, yaml.CollectionEndEvent):
            n, anchor = stack.pop()
            if anchor is not None:
                sizes[anchor] = n
                open_anchors.discard(anchor)
            if stack:
                stack[-1][0] += n
            continue  # its nodes were counted in ``total`` as they came
        else:
            continue
        if stack:
            stack[-1][0] += n
        total += n
        if total > limits.max_nodes:
            what = f"expands to more than {limits.max_nodes} nodes" + (" through aliases" if aliases else "")
            raise YamlInputError(f"{_line(ev)}{what}")


def _problem(e: yaml.YAMLError) -> str:
    mark = getattr(e, "problem_mark", None)
    where = f"line {mark.line + 1}: " if mark is not None else ""
    problem = getattr(e, "problem", None) or getattr(e, "reason", None) or ""
    problem = " ".join(str(problem).split())
    return f"{where}not valid YAML" + (f" ({problem})" if problem else "")


def loads(text: str | bytes, *, source: str = "input", limits: YamlLimits = DEFAULT_LIMITS) -> Any:
    """The one YAML document in ``text`` (bytes must be UTF-8), within ``limits``; YamlInputError naming
    ``source`` otherwise."""
    if isinstance(text, bytes):
        if len(text) > limits.max_bytes:
            raise YamlInputError(f"{source}: larger than {limits.max_bytes} bytes")
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise YamlInputError(f"{source}: not UTF-8 text (byte 0x{text[e.start]:02x} at offset {e.start})") from None
    elif len(text) > limits.max_bytes:
        raise YamlInputError(f"{source}: larger than {limits.max_bytes} characters")
    try:
        check_events(text, limits)
        return yaml.load(text, Loader=_NoDuplicateLoader)  # noqa: S506 - a SafeLoader subclass
    except YamlInputError as e:
        raise YamlInputError(f"{source}: {e}") from None
    except yaml.YAMLError as e:
        raise YamlInputError(f"{source}: {_problem(e)}") from None
    except (ValueError, TypeError, OverflowError, RecursionError) as e:  # a scalar the constructor cannot make
        msg = " ".join(str(e).split())[:200]
        raise YamlInputError(f"{source}: not valid YAML ({type(e).__name__}: {msg})") from None


def load_file(path: Path | str, *, limits: YamlLimits = DEFAULT_LIMITS) -> Any:
    """The YAML document in the file at ``path``, read as a regular file of at most ``max_bytes``
    (:func:`tfservo.core.inputs.read_regular`: a FIFO, a device or a symlink is refused, never waited on);
    YamlInputError naming the file otherwise."""
    path = Path(path)
    try:
        data = read_regular(path, max_bytes=limits.max_bytes, limit_hint="the limit of a YAML input")
    except InputFileError as e:
        raise YamlInputError(str(e)) from None
    return loads(data, source=str(path), limits=limits)
