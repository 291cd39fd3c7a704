"""Loading YAML configuration files: `extends`, duplicate keys, and one-line errors.

A config file may name a base file with `extends: joint.yaml` (a path relative to the
file itself, or a list of such paths applied in order). The base is loaded first and the
file's own keys are merged over it: mappings merge key by key, everything else replaces.

Every leaf remembers the file and line it came from, so a validation error in a value
inherited from `joint.yaml` is reported against `joint.yaml`, not against the rig file
that extends it.

This lives in `hal` (not `pneuctl`) because the SIL plant's public API
(`hal.sil.Plant.from_config`) reads config files and `hal` never imports `pneuctl`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pydantic
import yaml

Origin = tuple[str, int]  # (file as shown to the user, 1-based line)


class ConfigError(Exception):
    """A user error in a config file: one or more one-line messages, never a traceback."""

    def __init__(self, lines: list[str] | str):
        self.lines = [lines] if isinstance(lines, str) else list(lines)
        super().__init__("\n".join(self.lines))


@dataclass
class ConfigTree:
    """The merged, not yet validated content of a config file and its bases."""

    data: dict[str, Any]
    origins: dict[tuple, Origin] = field(default_factory=dict)
    file: str = ""  # the root file, as the user named it
    files: list[str] = field(default_factory=list)  # every file read, bases first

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


def _construct(loader: yaml.SafeLoader, node: yaml.Node, fname: str, prefix: tuple,
               origins: dict[tuple, Origin]) -> Any:
    if isinstance(node, yaml.MappingNode):
        loader.flatten_mapping(node)
        out: dict[Any, Any] = {}
        for knode, vnode in node.value:
            key = loader.construct_object(knode, deep=True)
            if not isinstance(key, str):
                raise ConfigError(f"{fname}: line {knode.start_mark.line + 1}: "
                                  f"{'.'.join(map(str, prefix)) or 'top level'}: keys must be text (got {key!r})")
            if key in out:
                raise ConfigError(f"{fname}: line {knode.start_mark.line + 1}: "
                                  f"{'.'.join(prefix + (key,))}: duplicate key (first given on line "
                                  f"{origins[prefix + (key,)][1]})")
            origins[prefix + (key,)] = (fname, knode.start_mark.line + 1)
            out[key] = _construct(loader, vnode, fname, prefix + (key,), origins)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_construct(loader, v, fname, prefix + (i,), origins) for i, v in enumerate(node.value)]
    return loader.construct_object(node, deep=True)


def _read_one(path: Path, fname: str, via: str | None = None) -> tuple[dict, dict[tuple, Origin]]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if via is not None:  # blame the file whose `extends` names it
            raise ConfigError(f"{via}: extends: {fname}: file not found") from None
        raise ConfigError(f"{fname}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{fname}: is a directory, not a config file") from None
    except OSError as e:
        raise ConfigError(f"{fname}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{fname}: not a UTF-8 text file (byte {e.start})") from None
    origins: dict[tuple, Origin] = {}
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        data = {} if node is None else _construct(loader, node, fname, (), origins)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        raise ConfigError(f"{fname}: {where}YAML syntax error: {_yaml_problem(e)}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{fname}: YAML error: {e}") from None
    finally:
        loader.dispose()
    if not isinstance(data, dict):
        raise ConfigError(f"{fname}: top level must be a mapping of sections (got {type(data).__name__})")
    return data, origins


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


def _drop_below(origins: dict[tuple, Origin], data: dict, prefix: tuple = ()) -> None:
    """Forget inherited origins under keys that the overriding file replaced wholesale."""
    for k, v in data.items():
        if not isinstance(v, dict):
            key = prefix + (k,)
            for o in [o for o in origins if len(o) > len(key) and o[: len(key)] == key]:
                del origins[o]
        else:
            _drop_below(origins, v, prefix + (k,))


def _load(path: Path, stack: list[Path], files: list[str],
          via: str | None = None) -> tuple[dict, dict[tuple, Origin]]:
    real = path.resolve()
    fname = display_path(path)
    if real in stack:
        chain = " -> ".join(display_path(p) for p in stack + [real])
        raise ConfigError(f"{display_path(stack[-1])}: extends: loop {chain}")
    data, origins = _read_one(path, fname, via)
    files.append(fname)
    ext = data.pop("extends", None)
    if ext is None:
        return data, origins
    bases = [ext] if isinstance(ext, str) else ext
    if not isinstance(bases, list) or not all(isinstance(b, str) for b in bases):
        raise ConfigError(f"{fname}: extends: must be a file name or a list of file names (got {ext!r})")
    merged: dict = {}
    merged_origins: dict[tuple, Origin] = {}
    for b in bases:
        bdata, borigins = _load(path.parent / b, stack + [real], files, via=fname)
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
    data, origins = _load(p, [], files)
    return ConfigTree(data=data, origins=origins, file=display_path(p), files=files)


def _fmt_value(v: Any) -> str:
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, list):
        return "a list"
    return repr(v) if isinstance(v, str) else str(v)


def _fmt_bound(v: Any) -> str:
    """A schema limit as written in the schema: `0`, not `0.0`; `1e-05` stays as it is."""
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return str(v)


def _message(err: dict) -> str:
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
        return f"unknown key{got}"
    if t == "finite_number":
        return f"must be a finite number{got}"
    if t in ("float_parsing", "float_type"):
        return f"must be a number{got}"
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


def validation_lines(exc: pydantic.ValidationError, tree: ConfigTree,
                     model: type[pydantic.BaseModel], prefix: tuple = ()) -> list[str]:
    """One line per validation error: `file: dotted.path: message`."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = prefix + tuple(p for p in err["loc"] if p != "__root__")
        origin = tree.origin(loc)
        if err["type"] == "missing" and origin is not None and len(loc) > 1:
            origin = tree.origin(loc[:-1])
        fname = origin[0] if origin else tree.file
        msg = _message(dict(err))
        if err["type"] == "extra_forbidden":
            allowed = _allowed_keys(model, tuple(err["loc"][:-1]))
            if allowed:
                msg += f"; allowed here: {', '.join(allowed)}"
        path = ".".join(str(p) for p in loc) or "top level"
        lines.append(f"{fname}: {path}: {msg}")
    return lines


def validate(model: type[pydantic.BaseModel], tree: ConfigTree, section: str | None = None):
    """Validate the whole tree (or one top-level `section`) into `model`, or raise ConfigError."""
    data = tree.data if section is None else tree.data.get(section, {})
    prefix = () if section is None else (section,)
    if data is None:
        data = {}
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as e:
        raise ConfigError(validation_lines(e, tree, model, prefix)) from None
