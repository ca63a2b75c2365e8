"""Safe YAML loading that remembers where every value came from.

Nodes are composed (never constructed) first, so that a ``!!python/...`` tag is
refused before any object exists.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import yaml

from normsim.errors import OntologyError
from normsim.files import FileRefused, read_regular

MAX_BYTES = 1024 * 1024
MAX_NODES = 100_000  # bounds alias expansion ("billion laughs")
MAX_DEPTH = 64  # nested collections: PyYAML composes recursively, so this is checked on the tokens first
_OPEN = (yaml.FlowSequenceStartToken, yaml.FlowMappingStartToken, yaml.BlockSequenceStartToken, yaml.BlockMappingStartToken)
_CLOSE = (yaml.FlowSequenceEndToken, yaml.FlowMappingEndToken, yaml.BlockEndToken)

NodePath = tuple[str | int, ...]

_STD = "tag:yaml.org,2002:"
_ALLOWED_TAGS = {_STD + t for t in ("str", "int", "float", "bool", "null", "seq", "map", "merge")}
_TIMESTAMP = _STD + "timestamp"
_CHECKED_SCALARS = {_STD + t for t in ("int", "float", "bool")}


@dataclass(frozen=True)
class Pos:
    """Where a node starts (1-based), and for scalars where each source line of its text starts.

    ``segments`` holds ``(offset in the value, line, col)`` per source line, so an
    offset inside a (possibly folded or quoted) scalar maps back into the file.
    """

    line: int
    col: int
    segments: tuple[tuple[int, int, int], ...] = ()

    def at(self, offset: int) -> tuple[int, int]:
        """The file position of character ``offset`` of the scalar's value."""
        start, line, col = 0, self.line, self.col
        for seg_start, seg_line, seg_col in self.segments:
            if seg_start > offset:
                break
            start, line, col = seg_start, seg_line, seg_col
        return line, col + offset - start


@dataclass
class PositionMap:
    """Node path (``("norms", 0, "activation")``) to the positions of its key and its value."""

    keys: dict[NodePath, Pos] = field(default_factory=dict)
    values: dict[NodePath, Pos] = field(default_factory=dict)

    def locate(self, path: NodePath) -> tuple[int | None, int | None]:
        """The key's position of the deepest existing prefix of ``path``."""
        for end in range(len(path), -1, -1):
            pos = self.keys.get(tuple(path[:end]))
            if pos is not None:
                return pos.line, pos.col
        return None, None


@dataclass
class YamlDoc:
    """A loaded YAML file: its data and where each part of it was written."""

    file: str
    data: Any
    positions: PositionMap


def load_yaml(path: str | os.PathLike[str]) -> YamlDoc:
    """Read a YAML file safely: at most 1 MiB, one document, standard tags only, unique keys."""
    name = str(path)
    try:
        raw = read_regular(path, MAX_BYTES)  # a FIFO, a device or a symlink loop is refused, not read
    except FileRefused as exc:
        raise OntologyError(str(exc).replace(f"the {MAX_BYTES} allowed", "the 1 MiB allowed"), file=name) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise OntologyError(f"file is not UTF-8 text ({exc.reason} at byte {exc.start})", file=name) from None
    return parse_yaml(text, file=name)


def parse_yaml(text: str, *, file: str, empty_ok: bool = False) -> YamlDoc:
    """Parse YAML text; ``file`` names it in errors. An empty document is an error unless ``empty_ok``."""
    loader = None
    try:
        # The reader checks every character as the loader is made: a control character fails here.
        loader = yaml.SafeLoader(text)
        _check_depth(text, file)
        node = loader.get_single_node()
        if node is None:
            if empty_ok:
                return YamlDoc(file, None, PositionMap())
            raise OntologyError("file is empty (no YAML document)", file=file)
        positions = PositionMap()
        _Walker(text.splitlines(), file, positions, loader).walk(node, ())
        return YamlDoc(file, loader.construct_document(node), positions)
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        col = exc.position - (text.rfind("\n", 0, exc.position) + 1) + 1
        what = f"character #x{exc.character:04x}" if isinstance(exc.character, int) else f"byte {exc.character!r}"
        raise OntologyError(f"YAML syntax error: {what} is not allowed ({exc.reason})", file=file, line=line, col=col) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = " ".join(p for p in (exc.context, exc.problem) if p)
        line, col = (mark.line + 1, mark.column + 1) if mark else (None, None)
        raise OntologyError(f"YAML syntax error: {problem}", file=file, line=line, col=col) from None
    except yaml.YAMLError as exc:
        raise OntologyError(f"YAML error: {exc}", file=file) from None
    finally:
        if loader is not None:
            loader.dispose()


def _check_depth(text: str, file: str) -> None:
    """Refuse collections nested deeper than MAX_DEPTH, from the scanner's tokens (no recursion)."""
    depth = 0
    for token in yaml.scan(text, Loader=yaml.SafeLoader):
        if isinstance(token, _OPEN):
            depth += 1
            if depth > MAX_DEPTH:
                mark = token.start_mark
                raise OntologyError(f"collections nested more than {MAX_DEPTH} deep", file=file,
                                    line=mark.line + 1, col=mark.column + 1)
        elif isinstance(token, _CLOSE):
            depth -= 1


class _Walker:
    """Checks a composed node tree and records the position of every path in it."""

    def __init__(self, lines: list[str], file: str, positions: PositionMap, loader: yaml.SafeLoader | None = None) -> None:
        self.lines = lines
        self.file = file
        self.positions = positions
        self.loader = loader
        self.count = 0
        self.open: set[int] = set()  # the collections being walked: an alias to one of them is a loop

    def error(self, node: yaml.Node, message: str) -> OntologyError:
        return OntologyError(message, file=self.file, line=node.start_mark.line + 1, col=node.start_mark.column + 1)

    def walk(self, node: yaml.Node, path: NodePath, key: yaml.Node | None = None) -> None:
        self.count += 1
        if self.count > MAX_NODES:
            raise self.error(node, f"document has more than {MAX_NODES} nodes (aliases expanded)")
        self.check_tag(node)
        if isinstance(node, yaml.ScalarNode):
            self.check_scalar(node)
        value_pos = self.scalar_pos(node) if isinstance(node, yaml.ScalarNode) else _start(node)
        self.positions.values.setdefault(path, value_pos)
        self.positions.keys.setdefault(path, _start(key) if key is not None else value_pos)
        if isinstance(node, yaml.ScalarNode):
            return
        if len(path) >= MAX_DEPTH:  # aliases nest what the text does not
            raise self.error(node, f"collections nested more than {MAX_DEPTH} deep (aliases expanded)")
        if id(node) in self.open:
            raise self.error(node, "an alias refers to a collection that contains it (a recursive alias): "
                                   "write the value out instead")
        self.open.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            for index, item in enumerate(node.value):
                self.walk(item, path + (index,))
        elif isinstance(node, yaml.MappingNode):
            self.walk_mapping(node, path)
        self.open.discard(id(node))

    def walk_mapping(self, node: yaml.MappingNode, path: NodePath) -> None:
        seen: set[tuple[str, str]] = set()
        for key, value in node.value:
            self.check_tag(key)
            if not isinstance(key, yaml.ScalarNode):
                raise self.error(key, "mapping keys must be plain scalars")
            if (key.tag, key.value) in seen:
                raise self.error(key, f"duplicate key '{key.value}'")
            seen.add((key.tag, key.value))
            self.walk(value, path + (key.value,), key)

    def check_tag(self, node: yaml.Node) -> None:
        if node.tag == _TIMESTAMP:
            node.tag = _STD + "str"  # keep dates as the text written, not datetime objects
        elif node.tag not in _ALLOWED_TAGS:
            tag = node.tag.replace(_STD, "!!")
            raise self.error(node, f"tag {tag} is not allowed (only plain YAML data: str, int, float, bool, null, lists, mappings)")

    def check_scalar(self, node: yaml.ScalarNode) -> None:
        """An explicitly tagged scalar (``!!int x``) must construct: PyYAML raises plain ValueErrors otherwise."""
        if self.loader is None or node.tag not in _CHECKED_SCALARS:
            return
        try:
            self.loader.yaml_constructors[node.tag](self.loader, node)
        except Exception:  # ValueError, KeyError, ...: the text is no value of the tag's type
            tag = node.tag.replace(_STD, "!!")
            raise self.error(node, f"{node.value!r} is not a valid {tag}") from None

    def scalar_pos(self, node: yaml.ScalarNode) -> Pos:
        start, end = node.start_mark, node.end_mark
        if node.style in ("|", ">"):
            return Pos(start.line + 1, start.column + 1, self.block_segments(node))
        quote = 1 if node.style in ("'", '"') else 0
        segments = [(0, start.line + 1, start.column + 1 + quote)]
        first = self.lines[start.line][start.column + quote :] if start.line < len(self.lines) else ""
        offset = len(first.rstrip()) + 1
        for number in range(start.line + 1, min(end.line + 1, len(self.lines))):
            text = self.lines[number]
            stripped = text.strip()
            if stripped:  # a blank line folds into a newline of its own
                segments.append((offset, number + 1, len(text) - len(text.lstrip()) + 1))
                offset += len(stripped) + 1
        return Pos(start.line + 1, start.column + 1, tuple(segments))

    def block_segments(self, node: yaml.ScalarNode) -> tuple[tuple[int, int, int], ...]:
        start, end = node.start_mark, node.end_mark
        stop = min(end.line + (1 if end.column else 0), len(self.lines))
        content = self.lines[start.line + 1 : stop]
        indents = [len(t) - len(t.lstrip()) for t in content if t.strip()]
        if not indents:
            return ()
        indent, segments, offset = indents[0], [], 0
        for number, text in enumerate(content, start=start.line + 2):
            if not text.strip():
                offset += 1 if node.style == "|" else 0
                continue
            if len(text) - len(text.lstrip()) < indent:
                break
            segments.append((offset, number, indent + 1))
            offset += len(text) - indent + 1
        return tuple(segments)


def _start(node: yaml.Node) -> Pos:
    return Pos(node.start_mark.line + 1, node.start_mark.column + 1)


def dump_yaml(data: Any) -> str:
    """Block-style YAML in the data's own key order."""
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True, default_flow_style=False)
