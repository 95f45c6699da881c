"""A pydantic settings model as command-line settings: ``--config FILE`` (YAML or JSON of the
model's fields, nested as the model is), repeatable ``--set PATH=VALUE`` dotted overrides and
``--list-settings`` — all read off the model's own fields (annotation, constraints, default,
description), so a knob is declared once, in the model.

Why by hand over pydantic and not tyro or draccus: both generate one flag per field
(``--model.temperature 0.05``), which would put every research knob back into ``--help``; the
contract here is a few user options plus ``--set`` / ``--config`` / ``--list-settings``, and
draccus wants dataclasses, not the pydantic models the checkpoints store. What is written here is
the walk over ``model_fields`` and one-line error messages; parsing and validation are pydantic's.
"""

from __future__ import annotations

import difflib
import inspect
import json
import re
import textwrap
import types
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import annotated_types
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic_core import to_jsonable_python

from studio.commands.exceptions import CommandError


class Setting(BaseModel):
    """One settable knob, as ``--list-settings`` prints it."""

    model_config = ConfigDict(frozen=True)

    path: str
    type: str
    default: Any
    description: str


def nested_model(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model a field holds (``Model`` or ``Model | None``), else None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if get_origin(annotation) in (Union, types.UnionType):
        members = [a for a in get_args(annotation) if a is not type(None)]
        if len(members) == 1 and isinstance(members[0], type) and issubclass(members[0], BaseModel):
            return members[0]
    return None


def settings(model: type[BaseModel], defaults: BaseModel | None = None, prefix: str = "") -> list[Setting]:
    """Every leaf field of ``model`` and of the models nested in it, by dotted path, with its default
    (``defaults``' value where the enclosing model sets one, else the field's own)."""
    described = docstring_attributes(model)
    rows = []
    for name, field in model.model_fields.items():
        default = getattr(defaults, name) if defaults is not None else field.get_default(call_default_factory=True)
        inner = nested_model(field.annotation)
        if inner is not None:
            rows.extend(settings(inner, default if isinstance(default, inner) else None, f"{prefix}{name}."))
            continue
        rows.append(Setting(path=prefix + name, type=type_name(field.annotation, field.metadata),
                            default=to_jsonable_python(default),
                            description=_plain(field.description or described.get(name, ""))))
    return rows


def groups(model: type[BaseModel], prefix: str = "") -> dict[str, str]:
    """The nested models' paths and their fields' descriptions (``{"model": "The architecture..."}``)."""
    described = docstring_attributes(model)
    found = {}
    for name, field in model.model_fields.items():
        inner = nested_model(field.annotation)
        if inner is not None:
            found[prefix + name] = _plain(field.description or described.get(name, ""))
            found.update(groups(inner, f"{prefix}{name}."))
    return found


def type_name(annotation: Any, metadata: Iterable[Any] = ()) -> str:
    """``float > 0, <= 1``, ``cosine|constant``, ``int >= 1, or null``: the type as a user writes it."""
    bounds = [f"{symbol} {_number(getattr(item, attr))}" for item in metadata
              for kind, attr, symbol in ((annotated_types.Gt, "gt", ">"), (annotated_types.Ge, "ge", ">="),
                                         (annotated_types.Lt, "lt", "<"), (annotated_types.Le, "le", "<="))
              if isinstance(item, kind)]
    nullable = get_origin(annotation) in (Union, types.UnionType) and type(None) in get_args(annotation)
    members = [a for a in get_args(annotation) if a is not type(None)] if nullable else [annotation]
    name = " or ".join(_bare_type_name(a) for a in members)
    if bounds:
        name += " " + ", ".join(bounds)
    return f"{name}, or null" if nullable and bounds else f"{name} or null" if nullable else name


def _number(value: float) -> str:
    """``1000000`` and ``0.5`` as written (a float bound of a whole value without its ``.0``)."""
    return str(int(value)) if float(value).is_integer() else repr(value)


def _bare_type_name(annotation: Any) -> str:
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is Literal:
        return "|".join(str(a) for a in args)
    if origin in (Union, types.UnionType):
        members = [_bare_type_name(a) for a in args if a is not type(None)]
        return " or ".join(members) + (" or null" if type(None) in args else "")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"[{_bare_type_name(args[0])}, ...]"
        return "[" + ", ".join(_bare_type_name(a) for a in args) + "]"
    if isinstance(annotation, type):
        return {"str": "text", "bool": "true|false"}.get(annotation.__name__, annotation.__name__)
    return str(annotation)


def docstring_attributes(model: type) -> dict[str, str]:
    """Field descriptions from a Google-style ``Attributes:`` section of the class docstring, for
    models whose fields do not carry ``Field(description=...)`` yet (``name: text`` entries,
    ``a, b: text`` for several)."""
    lines = (inspect.getdoc(model) or "").splitlines()
    found: dict[str, list[str]] = {}
    current: list[str] = []
    inside = False
    for line in lines:
        indent = len(line) - len(line.lstrip())
        if line.strip() == "Attributes:":
            inside = True
            continue
        if not inside or not line.strip():
            continue
        if indent == 0:
            break
        entry = re.match(r"^\s{4}([\w, ]+):\s*(.*)$", line)
        if indent == 4 and entry:
            current = [entry.group(2)]
            for name in entry.group(1).split(","):
                found[name.strip()] = current
        elif current:
            current.append(line.strip())
    return {name: " ".join(parts) for name, parts in found.items()}


def _plain(text: str) -> str:
    """Sphinx roles and double backticks as plain text, whitespace folded."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", text)
    return " ".join(text.replace("``", "").split())


# ------------------------------------------------------------------ setting values


def parse_assignment(text: str) -> tuple[str, Any]:
    """``PATH=VALUE`` → (path, value): the value as JSON where it parses (``0.05``, ``true``,
    ``null``, ``[1, 2]``), else as the text itself (``cosine``)."""
    path, equals, raw = text.partition("=")
    path = path.strip()
    if not equals or not path:
        raise CommandError(f"--set {text!r}: expected PATH=VALUE, e.g. --set learning_rate=0.0005")
    try:
        value = json.loads(raw)
    except ValueError:
        value = raw
    return path, value


def check_path(model: type[BaseModel], path: str, source: str, list_hint: str) -> None:
    """Refuse a dotted path that names no field of ``model`` (a whole nested model may be set)."""
    current: type[BaseModel] | None = model
    parts = path.split(".")
    for depth, part in enumerate(parts):
        fields = current.model_fields if current is not None else {}
        if part not in fields:
            raise CommandError(f"{source}: no setting {path!r}{_suggestion(model, path)} ({list_hint} lists them)")
        current = nested_model(fields[part].annotation)
        if current is None and depth < len(parts) - 1:
            raise CommandError(f"{source}: {'.'.join(parts[:depth + 1])} is a single setting, not a group "
                               f"({list_hint} lists them)")


def _suggestion(model: type[BaseModel], path: str) -> str:
    """``; did you mean a or b?`` for the known paths nearest ``path``: its initials (``lr``), then
    by spelling, then those sharing its last part."""
    known = [s.path for s in settings(model)] + list(groups(model))
    tail = path.rsplit(".", 1)[-1]

    def last(k: str) -> str:
        return k.rsplit(".", 1)[-1]

    initials = [k for k in known if "_" in last(k) and "".join(w[:1] for w in last(k).split("_")) == tail]
    sharing = [k for k in known if tail and (tail in last(k) or last(k) in tail)]
    close = list(dict.fromkeys(initials + difflib.get_close_matches(path, known, n=3, cutoff=0.6) + sharing))[:3]
    if not close:
        return ""
    return f"; did you mean {close[0]}?" if len(close) == 1 else \
        f"; did you mean {', '.join(close[:-1])} or {close[-1]}?"


def put(data: dict, path: str, value: Any) -> None:
    """Set ``data[a][b][c] = value`` for ``a.b.c``, making (or replacing non-dict) levels as needed."""
    *parents, last = path.split(".")
    for part in parents:
        if not isinstance(data.get(part), dict):
            data[part] = {}
        data = data[part]
    data[last] = value


def leaf_paths(data: dict, prefix: str = "") -> Iterator[str]:
    """The dotted paths of a nested dict's values that are not themselves dicts."""
    for key, value in data.items():
        if isinstance(value, dict) and value:
            yield from leaf_paths(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}"


def read_config_file(path: str) -> dict:
    """A ``--config`` file's settings: JSON for ``*.json``, YAML otherwise, a mapping at the top."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CommandError(f"--config {path}: cannot read it ({exc.strerror or exc})") from exc
    as_json = path.endswith(".json")
    try:
        data = json.loads(text) if as_json else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as exc:
        raise CommandError(f"--config {path}: not valid {'JSON' if as_json else 'YAML'} "
                           f"({' '.join(str(exc).split())})") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise CommandError(f"--config {path}: expected a mapping of settings, got {type(data).__name__}")
    return data


def validated(model: type[BaseModel], data: dict, sources: dict[str, str], list_hint: str) -> BaseModel:
    """``model`` from ``data``; its first validation error as one line naming the setting, what
    was expected and where the value came from (``sources``: dotted path → ``--set`` etc.)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise CommandError(setting_error(exc, model, sources, list_hint)) from None


def setting_error(exc: ValidationError, model: type[BaseModel], sources: dict[str, str], list_hint: str) -> str:
    first = exc.errors()[0]
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in first["loc"]).lstrip(".")
    named = ".".join(str(p) for p in first["loc"] if isinstance(p, str))
    source = next((sources[p] for p in _prefixes(named) if p in sources), None)
    origin = f" (from {source})" if source else ""
    message = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        return f"no setting {where!r}{origin}{_suggestion(model, named)} ({list_hint} lists them)"
    if first["type"] == "value_error" or not where:  # a check across fields: its message names them
        return f"invalid settings{' in ' + where if where else ''}{origin}: {message}"
    hint = " (a list is written as JSON: [1, 2.5])" if first["type"] in ("tuple_type", "list_type") else ""
    return f"invalid setting {where}{origin}: {message}, got {json.dumps(to_jsonable_python(first['input']))}{hint}"


def _top_group(path: str) -> str:
    return path.split(".", 1)[0] if "." in path else ""


def _prefixes(path: str) -> list[str]:
    """``a.b.c`` → ``["a.b.c", "a.b", "a"]``."""
    parts = path.split(".")
    return [".".join(parts[:n]) for n in range(len(parts), 0, -1)] if path else []


def format_settings(model: type[BaseModel], defaults: BaseModel | None, notes: dict[str, str]) -> str:
    """The ``--list-settings`` text: each group's description, then its settings (path, type,
    default, description; ``notes`` adds e.g. the user option that also sets a path)."""
    lines = []
    headers = groups(model)
    shown: set[str] = set()
    rows = settings(model, defaults)
    order = list(dict.fromkeys(_top_group(r.path) for r in rows))
    rows.sort(key=lambda r: (_top_group(r.path) != "", order.index(_top_group(r.path))))  # stable: fields' order
    for row in rows:
        for group in reversed(_prefixes(row.path)[1:]):
            if group in headers and group not in shown:
                shown.add(group)
                lines += ["", *textwrap.wrap(f"{group}.*  {headers[group]}", width=100, subsequent_indent="  ")]
        note = f" [{notes[row.path]}]" if row.path in notes else ""
        lines.append(f"  {row.path}  ({row.type}; default {json.dumps(row.default)}){note}")
        lines += textwrap.wrap(row.description, width=100, initial_indent=" " * 6, subsequent_indent=" " * 6)
    return "\n".join(lines).lstrip("\n")
