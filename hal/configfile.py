"""Loading YAML configuration files: `extends`, duplicate keys, and one-line errors.

A config file may name a base file with `extends: joint.yaml` (a path relative to the
file itself, or a list of such paths applied in order). The base is loaded first and the
file's own keys are merged over it: mappings merge key by key, everything else replaces.

Every leaf remembers the file and line it came from, so a validation error in a value
inherited from `joint.yaml` is reported against `joint.yaml`, not against the rig file
that extends it.

Every input is bounded before it can cost much: a config file is a regular file named
`*.yaml` or `*.yml` of at most 256 KiB, read by the one bounded reader every file pneuctl
opens goes through (hal.boundedread: a FIFO or a device never blocks or streams forever); a
control character in it is one line with its line, column and escaped code; its YAML may nest at
most 32 levels and expand (aliases, merge keys) to at most 50000 values; an `extends` tree
reads at most 64 files. Values a message echoes are cut to 40 characters, and a file none of
whose top-level keys belongs in the schema is refused as "not a config" without echoing any
of its content, so a file that is not a config (`extends: /etc/shadow`) is never printed.

This lives in `hal` (not `pneuctl`) because the SIL plant's public API
(`hal.sil.Plant.from_config`) reads config files and `hal` never imports `pneuctl`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pydantic
import yaml

from hal.boundedread import UnreadableFile, decode, read_bounded

Origin = tuple[str, int]  # (file as shown to the user, 1-based line)

# 256 KiB: joint.yaml is 3 kB, the longest shipped scenario 2 kB. PyYAML's pure-Python parser
# (kept for its precise error messages) is slow, so this bound also keeps the worst file's load
# to seconds (docs/design.md, "Config in two packages", has the measurement)
MAX_FILE_BYTES = 256 << 10
MAX_NODES = 50_000  # values after alias and merge-key expansion, all files of one load together
MAX_DEPTH = 32  # nesting levels (a config needs 4, a scenario with nested repeats about 10)
MAX_FILES = 64  # files read for one `extends` tree (bases named twice count twice)
CONFIG_SUFFIXES = (".yaml", ".yml")
ECHO_MAX = 40  # characters of a value or key that an error message echoes

class ConfigError(Exception):
    """A user error in a config file: one or more one-line messages, never a traceback."""

    def __init__(self, lines: list[str] | str):
        self.lines = [lines] if isinstance(lines, str) else list(lines)
        super().__init__("\n".join(self.lines))


class FieldProblems(ValueError):
    """Cross-field problems raised by a validator, each blamed on a field, not on the model.

    `problems` holds (locs, message) pairs; `locs` is one path relative to the model that
    raises, or a list of candidate paths of which the one written closest to the file the user
    named is blamed (an inherited default should not be blamed for a value set on top of it).
    `validation_lines` turns each pair into its own `file: dotted.path: message` line.
    """

    def __init__(self, problems: Sequence[tuple[tuple | list[tuple], str]]):
        self.problems = [(locs if isinstance(locs, list) else [locs], msg) for locs, msg in problems]
        super().__init__("; ".join(f"{'.'.join(map(str, locs[0]))}: {msg}" for locs, msg in self.problems))


@dataclass
class ConfigTree:
    """The merged, not yet validated content of a config file and its bases."""

    data: dict[str, Any]
    origins: dict[tuple, Origin] = field(default_factory=dict)
    file: str = ""  # the root file, as the user named it
    files: list[str] = field(default_factory=list)  # every file read, the named file first
    keys: dict[str, list[str]] = field(default_factory=dict)  # top-level keys each file wrote

    def origin(self, loc: tuple) -> Origin | None:
        """Where the value at `loc` (or its closest defined parent) was written."""
        for n in range(len(loc), 0, -1):
            o = self.origins.get(tuple(loc[:n]))
            if o is not None:
                return o
        return None


def display_path(path: Path) -> str:
    """A path as short as it is unambiguous: relative to the cwd when below it."""
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    if Path(path).is_absolute() and (rel == os.pardir or rel.startswith(os.pardir + os.sep)):
        return os.path.normpath(path)  # outside the cwd: "../../tmp/x.yaml" helps nobody
    return rel


def shorten(text: str, limit: int = ECHO_MAX) -> str:
    """`text` cut to `limit` characters, saying how long it was: error messages echo values
    and keys from files, and must not echo a whole file."""
    if len(text) <= limit:
        return text
    return f"{text[:limit - 3]}... ({len(text)} characters)"


def _key_text(key: Any) -> str:
    return shorten(str(key))


def _dotted(loc: tuple) -> str:
    return ".".join(_key_text(p) for p in loc)


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses, while composing, nesting deeper than MAX_DEPTH (the composer
    recurses per level, so a deep file would otherwise end in a RecursionError) and more than
    `budget` nodes (so a large file is refused before all of it is held in memory)."""

    def __init__(self, text: str, budget: int):
        super().__init__(text)
        self._depth = 0
        self._nodes = 0
        self._budget = budget

    def compose_node(self, parent, index):
        self._depth += 1
        self._nodes += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _TooDeep(self.peek_event().start_mark.line + 1)
            if self._nodes > self._budget:
                raise _TooMany(self.peek_event().start_mark.line + 1)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


class _TooMany(Exception):
    def __init__(self, line: int):
        self.line = line


class _TooDeep(Exception):
    def __init__(self, line: int):
        self.line = line


_MERGE_TAG = "tag:yaml.org,2002:merge"


def _expanded_size(root: yaml.Node, budget: int) -> int:
    """Number of values `root` constructs to, aliases and merge keys multiplied out.

    Aliases make the node graph a DAG whose expansion can be exponential in the file's size
    ("billion laughs"): size and height are memoised per node, so this costs one visit per
    distinct node, and it stops as soon as the count passes `budget`. Expanded nesting (an
    alias adds a level without indenting) is held to MAX_DEPTH; a node inside itself is refused.
    """
    memo: dict[int, tuple[int, int]] = {}  # id -> (values, levels) of the expanded node
    active: set[int] = set()

    def visit(node: yaml.Node, depth: int) -> tuple[int, int]:
        key = id(node)
        if key in active:
            raise _Recursive(node.start_mark.line + 1)
        if key not in memo:
            if depth > MAX_DEPTH:
                raise _TooDeep(node.start_mark.line + 1)
            active.add(key)
            n, h = 1, 0
            if isinstance(node, yaml.SequenceNode):
                children = node.value
            elif isinstance(node, yaml.MappingNode):
                children = [c for k, v in node.value for c in ((v,) if k.tag == _MERGE_TAG else (k, v))]
            else:
                children = []
            for c in children:
                cn, ch = visit(c, depth + 1)
                n += cn
                h = max(h, ch)
                if n > budget:
                    break
            active.discard(key)
            memo[key] = (n, h + 1)
        n, h = memo[key]
        if depth + h - 1 > MAX_DEPTH:
            raise _TooDeep(node.start_mark.line + 1)
        return n, h

    return visit(root, 1)[0]


class _Recursive(Exception):
    def __init__(self, line: int):
        self.line = line


def _construct(loader: yaml.SafeLoader, node: yaml.Node, fname: str, prefix: tuple,
               origins: dict[tuple, Origin]) -> Any:
    if isinstance(node, yaml.MappingNode):
        loader.flatten_mapping(node)
        out: dict[Any, Any] = {}
        for knode, vnode in node.value:
            where = f"{fname}: line {knode.start_mark.line + 1}: {_dotted(prefix) or 'top level'}"
            if not isinstance(knode, yaml.ScalarNode):
                kind = "a mapping" if isinstance(knode, yaml.MappingNode) else "a list"
                raise ConfigError(f"{where}: keys must be text (got {kind})")
            key = loader.construct_object(knode, deep=True)
            if not isinstance(key, str):
                raise ConfigError(f"{where}: keys must be text (got {shorten(repr(key))})")
            if key in out:
                raise ConfigError(f"{fname}: line {knode.start_mark.line + 1}: "
                                  f"{_dotted(prefix + (key,))}: duplicate key (first given on line "
                                  f"{origins[prefix + (key,)][1]})")
            origins[prefix + (key,)] = (fname, knode.start_mark.line + 1)
            out[key] = _construct(loader, vnode, fname, prefix + (key,), origins)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_construct(loader, v, fname, prefix + (i,), origins) for i, v in enumerate(node.value)]
    return loader.construct_object(node, deep=True)


def _read_text(path: Path, fname: str, via: str | None) -> str:
    """The text of a config file, after checking what the path names without opening it."""
    where = f"{via}: extends: {fname}" if via is not None else fname

    def config_name(_st: os.stat_result) -> None:
        real = Path(os.path.realpath(path))
        for name in (Path(path).name, real.name):  # the name given, then (through symlinks) the file's own
            if not name.lower().endswith(CONFIG_SUFFIXES):
                shown = "" if name == Path(path).name else f" (it is {shorten(str(real), 80)})"
                raise UnreadableFile(f"not a config file{shown}: a config file's name ends in .yaml or .yml")

    try:
        data = read_bounded(path, "config file", MAX_FILE_BYTES, check=config_name)
    except UnreadableFile as e:
        raise ConfigError(f"{where}: {e}") from None
    try:
        return decode(data)
    except UnreadableFile as e:
        raise ConfigError(f"{fname}: {e}") from None


def _read_one(path: Path, fname: str, via: str | None = None,
              budget: list[int] | None = None) -> tuple[dict, dict[tuple, Origin]]:
    text = _read_text(path, fname, via)
    origins: dict[tuple, Origin] = {}
    budget = budget if budget is not None else [MAX_NODES]
    try:
        loader = _Loader(text, budget[0])  # PyYAML's reader checks every character here, before parsing
    except yaml.reader.ReaderError as e:
        raise ConfigError(f"{fname}: {_unprintable(text, e)}") from None
    too_many = (f"holds more than {MAX_NODES} values" + ("" if budget[0] == MAX_NODES else
                " together with the files read before it") + " (YAML aliases and merge keys multiplied out); "
                "a config has a few hundred")
    try:
        node = loader.get_single_node()
        if node is not None:
            n = _expanded_size(node, budget[0])
            if n > budget[0]:
                raise ConfigError(f"{fname}: {too_many}")
            budget[0] -= n
        data = {} if node is None else _construct(loader, node, fname, (), origins)
    except _TooMany as e:
        raise ConfigError(f"{fname}: line {e.line}: {too_many}") from None
    except _TooDeep as e:
        raise ConfigError(f"{fname}: line {e.line}: nested more than {MAX_DEPTH} levels deep "
                          f"(aliases included); a config needs fewer than 10") from None
    except _Recursive as e:
        raise ConfigError(f"{fname}: line {e.line}: a YAML alias that contains itself") from None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        raise ConfigError(f"{fname}: {where}YAML syntax error: {shorten(_yaml_problem(e), 200)}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{fname}: YAML error: {shorten(str(e), 200)}") from None
    finally:
        loader.dispose()
    if not isinstance(data, dict):
        raise ConfigError(f"{fname}: top level must be a mapping of sections (got {type(data).__name__})")
    return data, origins


def _unprintable(text: str, e: yaml.reader.ReaderError) -> str:
    """Where the character PyYAML refuses is, and which it is, escaped: a control byte (NUL,
    BEL, ESC) printed raw would act on the terminal, or vanish from the message."""
    pos = e.position if isinstance(e.position, int) and 0 <= e.position <= len(text) else 0
    line = text.count("\n", 0, pos) + 1
    column = pos - (text.rfind("\n", 0, pos) + 1) + 1
    c = e.character if isinstance(e.character, int) else ord(text[pos]) if pos < len(text) else 0
    shown = f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}" if c < 0x10000 else f"\\U{c:08x}"
    return (f"line {line}, column {column}: the character {shown} is not allowed in YAML text (control characters "
            f"other than tab and line breaks, and unassigned ones, are not)")


def _yaml_problem(e: yaml.MarkedYAMLError) -> str:
    """PyYAML's problem, with its context when the problem alone does not say enough."""
    if not (e.problem and e.context):
        return e.problem or e.context or "invalid YAML"
    if e.problem.startswith("but "):  # "expected a single document in the stream, but found ..."
        return f"{e.context}, {e.problem}"
    ctx = e.context
    if e.context_mark and not (e.problem_mark and e.problem_mark.line == e.context_mark.line):
        ctx += f" started on line {e.context_mark.line + 1}"
    return f"{e.problem} ({ctx})"


def deep_merge(base: dict, over: dict) -> dict:
    """`over` merged onto `base`: mappings merge key by key, everything else replaces."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _leaf_paths(data: dict, prefix: tuple = ()) -> set[tuple]:
    out: set[tuple] = set()
    for k, v in data.items():
        if isinstance(v, dict):
            out |= _leaf_paths(v, prefix + (k,))
        else:
            out.add(prefix + (k,))
    return out


def _drop_below(origins: dict[tuple, Origin], data: dict) -> None:
    """Forget inherited origins under keys that the overriding file replaced wholesale."""
    replaced = _leaf_paths(data)
    if not replaced:
        return
    for o in [o for o in origins if any(o[:n] in replaced for n in range(1, len(o)))]:
        del origins[o]


def _load(path: Path, stack: list[Path], files: list[str], keys: dict[str, list[str]], budget: list[int],
          via: str | None = None) -> tuple[dict, dict[tuple, Origin]]:
    real = Path(os.path.realpath(path))  # not Path.resolve: a loop of symlinks is the reader's one line
    fname = display_path(path)
    if real in stack:
        chain = " -> ".join(display_path(p) for p in stack + [real])
        raise ConfigError(f"{display_path(stack[-1])}: extends: loop {chain}")
    if len(files) >= MAX_FILES:
        raise ConfigError(f"{via}: extends: more than {MAX_FILES} files to read for one config "
                          f"(bases named more than once count each time)")
    data, origins = _read_one(path, fname, via, budget)
    files.append(fname)
    keys[fname] = [k for k in data if k != "extends"]
    ext = data.pop("extends", None)
    if ext is None:
        return data, origins
    bases = [ext] if isinstance(ext, str) else ext
    if not isinstance(bases, list) or not all(isinstance(b, str) for b in bases):
        raise ConfigError(f"{fname}: extends: must be a file name or a list of file names "
                          f"(got {_fmt_value(ext)})")
    merged: dict = {}
    merged_origins: dict[tuple, Origin] = {}
    for b in bases:
        bdata, borigins = _load(path.parent / b, stack + [real], files, keys, budget, via=fname)
        merged = deep_merge(merged, bdata)
        _drop_below(merged_origins, bdata)
        merged_origins.update(borigins)
    _drop_below(merged_origins, data)
    merged_origins.update(origins)
    merged_origins.pop(("extends",), None)
    return deep_merge(merged, data), merged_origins


def load_tree(path: str | os.PathLike) -> ConfigTree:
    """Read `path` and its `extends` chain into one merged mapping with origins."""
    p = Path(path)
    files: list[str] = []
    keys: dict[str, list[str]] = {}
    data, origins = _load(p, [], files, keys, [MAX_NODES])
    return ConfigTree(data=data, origins=origins, file=display_path(p), files=files, keys=keys)


SET_ORIGIN = "--set"  # the origin of a value given on the command line (`--set plant.valve.area_max=1.5e-6`)


def parse_sets(items: Sequence[str]) -> list[tuple[tuple[str | int, ...], Any]]:
    """`KEY=VALUE` items of `--set` as (path, value): KEY a dotted path into the config (a
    number in it indexes a list), VALUE read as YAML reads a value in a file (`1.5e-6`, `true`,
    `[0.0, 4.0]`, `{on_fault: hold}`), so that a value means on the command line what it means
    in a file. ConfigError with one line per bad item."""
    out, lines = [], []
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        shown = shorten(item, 80)
        if not eq or not key:
            lines.append(f"{SET_ORIGIN} {shown!r}: give KEY=VALUE, a dotted key into the config and its value "
                         f"(e.g. plant.valve.area_max=1.5e-6)")
            continue
        parts = key.split(".")
        if not all(p.isidentifier() or p.isdigit() for p in parts):
            lines.append(f"{SET_ORIGIN} {shown!r}: the key must be dotted names (e.g. controller.torque_pid.kp)")
            continue
        try:
            value = yaml.load(text, Loader=lambda t: _Loader(t, MAX_NODES)) if text.strip() else None
        except (yaml.YAMLError, _TooDeep, _TooMany, _Recursive) as e:
            why = getattr(e, "problem", None) or "a YAML syntax error"
            lines.append(f"{SET_ORIGIN} {key}: the value {shorten(text)!r} is not a YAML value ({why})")
            continue
        if text.strip() == "" or value is None:
            lines.append(f"{SET_ORIGIN} {key}: no value after '='; give one (to use a field's default, leave "
                         f"--set out)")
            continue
        out.append((tuple(int(p) if p.isdigit() else p for p in parts), value))
    if lines:
        raise ConfigError(lines)
    return out


def with_sets(tree: ConfigTree, sets: Sequence[tuple[tuple[str | int, ...], Any]]) -> ConfigTree:
    """`tree` with the `--set` values written over it, each remembered as given by `--set` (so a
    validation error names `--set` and the key, as it names the file for a value in a file)."""
    if not sets:
        return tree
    import copy

    data = copy.deepcopy(tree.data)
    origins = dict(tree.origins)
    for path, value in sets:
        node: Any = data
        for i, part in enumerate(path[:-1]):
            at = ".".join(map(str, path[:i + 1]))
            if isinstance(node, dict) and not isinstance(part, int):
                nxt = node.get(part)
                if nxt is None:
                    if isinstance(path[i + 1], int):  # an item of a list that is not there
                        raise ConfigError(f"{SET_ORIGIN} {'.'.join(map(str, path))}: {at} has no item "
                                          f"{path[i + 1]} (a --set changes an item of a list; give the list "
                                          f"whole to make one: --set {at}=[...])")
                    nxt = node[part] = {}
            elif isinstance(node, list) and isinstance(part, int) and part < len(node):
                nxt = node[part]
            else:
                up = ".".join(map(str, path[:i])) or "top level"
                what = ("a section, not a list" if isinstance(node, dict) else f"a list with no item {part}"
                        if isinstance(node, list) else "a value here, not a section")
                raise ConfigError(f"{SET_ORIGIN} {'.'.join(map(str, path))}: {up} is {what}")
            node = nxt
        last = path[-1]
        if isinstance(node, dict) and not isinstance(last, int):
            node[last] = value
        elif isinstance(node, list) and isinstance(last, int) and last < len(node):
            node[last] = value
        else:
            what = ("a section, not a list" if isinstance(node, dict) else f"a list with no item {last}"
                    if isinstance(node, list) else "a value here, not a section")
            raise ConfigError(f"{SET_ORIGIN} {'.'.join(map(str, path))}: {'.'.join(map(str, path[:-1])) or 'top level'}"
                              f" is {what}")
        for o in [o for o in origins if o[:len(path)] == path]:
            del origins[o]
        origins[path] = (SET_ORIGIN, 0)
    return ConfigTree(data=data, origins=origins, file=tree.file, files=tree.files, keys=tree.keys)


def _fmt_value(v: Any) -> str:
    """A value as an error message echoes it: containers by kind, scalars cut to ECHO_MAX."""
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, list):
        return "a list"
    return shorten(repr(v) if isinstance(v, str) else str(v))


def _fmt_bound(v: Any) -> str:
    """A schema limit as written in the schema: `0`, not `0.0`; `1e-05` stays as it is."""
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return str(v)


_NUMBER_THEN_UNIT = re.compile(r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*[^\d\s.eE+-][^\n]*$")


def _unit_hint(value: Any) -> str:
    """A number written with its unit ("5 bar", "10 mm"): say that values are bare SI numbers."""
    if isinstance(value, str) and _NUMBER_THEN_UNIT.match(value):
        return "; write the value in SI units without a unit name (Pa, m, s, kg, N, N m, rad)"
    return ""


def error_message(err: dict) -> str:
    """One pydantic error as the house-style message: `must be > 0 (got -1)`."""
    t = err["type"]
    ctx = err.get("ctx") or {}
    got = f" (got {_fmt_value(err['input'])})" if "input" in err and t != "missing" else ""
    if t == "greater_than":
        return f"must be > {_fmt_bound(ctx['gt'])}{got}"
    if t == "greater_than_equal":
        return f"must be >= {_fmt_bound(ctx['ge'])}{got}"
    if t == "less_than":
        return f"must be < {_fmt_bound(ctx['lt'])}{got}"
    if t == "less_than_equal":
        return f"must be <= {_fmt_bound(ctx['le'])}{got}"
    if t == "missing":
        return "required but not given"
    if t == "extra_forbidden":
        if isinstance(err.get("input"), str):  # a key that is not ours may hold anything: say only its kind
            return "unknown key (got text)"
        return f"unknown key{got}"
    if t == "finite_number":
        return f"must be a finite number{got}"
    if t in ("float_parsing", "float_type"):
        return f"must be a number{got}" + _unit_hint(err.get("input"))
    if t in ("int_parsing", "int_type", "int_from_float"):
        return f"must be a whole number{got}"
    if t in ("bool_parsing", "bool_type"):
        return f"must be true or false{got}"
    if t in ("string_type",):
        return f"must be text{got}"
    if t in ("model_type", "model_attributes_type", "dict_type"):
        return f"must be a mapping of keys{got}"
    if t in ("list_type", "tuple_type"):
        return f"must be a list{got}"
    if t == "too_long":
        return f"must have at most {ctx.get('max_length')} items (got {ctx.get('actual_length')})"
    if t == "too_short":
        return f"must have at least {ctx.get('min_length')} items (got {ctx.get('actual_length')})"
    if t == "literal_error":
        return f"must be {ctx.get('expected')}{got}"
    if t in ("value_error", "assertion_error"):
        msg = str(ctx.get("error", err["msg"]))
        return msg
    return f"{err['msg'].rstrip('.')}{got}"


def _allowed_keys(model: type[pydantic.BaseModel], loc: tuple) -> list[str] | None:
    """The keys a model accepts at `loc` (for 'unknown key' messages)."""
    cur: Any = model
    for part in loc:
        if not (isinstance(cur, type) and issubclass(cur, pydantic.BaseModel)):
            return None
        f = cur.model_fields.get(part)
        if f is None:
            return None
        cur = f.annotation
        args = getattr(cur, "__args__", None)
        if args:  # Optional[Model] and similar unions: take the model member
            models = [a for a in args if isinstance(a, type) and issubclass(a, pydantic.BaseModel)]
            cur = models[0] if models else cur
    if isinstance(cur, type) and issubclass(cur, pydantic.BaseModel):
        return sorted(cur.model_fields)
    return None


def _blame(tree: ConfigTree, candidates: list[tuple]) -> tuple:
    """Of several fields a cross-field problem involves, the one written in the file read first
    (tree.files: the named file, then its bases as `extends` reads them); the first candidate
    when none is written anywhere."""
    rank = {SET_ORIGIN: -1, **{f: i for i, f in enumerate(tree.files)}}  # the command line before any file
    best, best_rank = candidates[0], len(rank) + 1
    for loc in candidates:
        o = tree.origins.get(loc)
        if o is not None and rank.get(o[0], len(rank)) < best_rank:
            best, best_rank = loc, rank.get(o[0], len(rank))
    return best


def problem_lines(tree: ConfigTree, problems: Sequence[tuple[tuple | list[tuple], str]]) -> list[str]:
    """`file: dotted.path: message` for (candidate fields, message) pairs, as FieldProblems holds."""
    lines = []
    for locs, msg in FieldProblems(problems).problems:
        at = _blame(tree, [tuple(c) for c in locs])
        origin = tree.origin(at)
        lines.append(f"{origin[0] if origin else tree.file}: {_dotted(at) or 'top level'}: {msg}")
    return lines


def validation_lines(exc: pydantic.ValidationError, tree: ConfigTree,
                     model: type[pydantic.BaseModel], prefix: tuple = ()) -> list[str]:
    """One line per validation error: `file: dotted.path: message`."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = prefix + tuple(p for p in err["loc"] if p != "__root__")
        problem = (err.get("ctx") or {}).get("error")
        if isinstance(problem, FieldProblems):
            lines += problem_lines(tree, [([loc + tuple(c) for c in locs], msg) for locs, msg in problem.problems])
            continue
        origin = tree.origin(loc)
        if err["type"] == "missing" and origin is not None and len(loc) > 1:
            origin = tree.origin(loc[:-1])
        fname = origin[0] if origin else tree.file
        msg = error_message(dict(err))
        if err["type"] == "extra_forbidden":
            allowed = _allowed_keys(model, tuple(err["loc"][:-1]))
            if allowed:
                msg += f"; allowed here: {', '.join(allowed)}"
        path = _dotted(loc) or "top level"
        lines.append(f"{fname}: {path}: {msg}")
    return lines


def _not_this_kind(model: type[pydantic.BaseModel], tree: ConfigTree) -> list[str]:
    """Files none of whose top-level keys the schema knows: not a file of this kind at all.

    Such a file (a key file, an unrelated YAML document) is refused as a whole, naming none of
    its keys or values, so a config never prints the content of a file that is not one.
    """
    known = set(model.model_fields)
    kind = model.__name__.lower()
    return [f"{f}: not a {kind} file: none of its {len(keys)} top-level keys is one a {kind} has "
            f"({', '.join(sorted(known))})"
            for f, keys in tree.keys.items() if keys and not known & set(keys)]


def validate(model: type[pydantic.BaseModel], tree: ConfigTree, section: str | None = None):
    """Validate the whole tree (or one top-level `section`) into `model`, or raise ConfigError."""
    data = tree.data if section is None else tree.data.get(section, {})
    prefix = () if section is None else (section,)
    if section is None:
        foreign = _not_this_kind(model, tree)
        if foreign:
            raise ConfigError(foreign)
    if data is None:
        data = {}
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as e:
        raise ConfigError(validation_lines(e, tree, model, prefix)) from None
