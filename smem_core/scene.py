"""Loading a scene: strict validation first, then defaults, then paths.

``load_scene(path_or_dict)`` returns a :class:`Scene` whose ``data`` is the
validated scene with every default filled and every relative path made
absolute (relative to the scene file's folder). Problems are collected and
raised together as one :class:`~smem_core.errors.SceneError` that names the
file, the JSON path, the bad value and what would be valid.
"""
from __future__ import annotations

import copy
import json
import math
import re
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import jsonschema

from .errors import SceneError, SmemError
from .params import Param, fill_defaults
from .registry import Registry
from .formulations import apply_formulation
from .scene_spec import BODY_KEYS, BODY_PARAMS, SECTIONS, SLOTS, Slot, section_keys
from .stages import Stage


def json_path(parts) -> str:
    """``["materials", 0, "parts"]`` -> ``$.materials[0].parts``."""
    out = "$"
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


def _dotted(path: str) -> list[str]:
    return [p for p in path.split(".") if p]


def _get(data: dict, dotted: str, default: Any = None) -> Any:
    cur: Any = data
    for key in _dotted(dotted):
        if not isinstance(cur, dict) or key not in cur:
            return default
        cur = cur[key]
    return cur


def _set(data: dict, dotted: str, value: Any) -> None:
    keys = _dotted(dotted)
    cur = data
    for key in keys[:-1]:
        cur = cur.setdefault(key, {})
    cur[keys[-1]] = value


def _describe_error(err: jsonschema.ValidationError, params: dict[str, Param] | None) -> str:
    """A user-facing sentence for one jsonschema error."""
    if err.validator == "additionalProperties":
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(allowed))
        return f"unknown key{'s' if len(extra) > 1 else ''} {', '.join(map(repr, extra))}; valid keys: {', '.join(allowed)}"
    if err.validator == "required":
        return err.message.replace("is a required property", "is required")
    msg = err.message
    name = err.path[-1] if err.path else None
    if params is not None and isinstance(name, str) and name in params:
        p = params[name]
        unit = f" [{p.unit}]" if p.unit else ""
        rng = p.describe_range()
        msg += f" ({p.doc}{unit}{'; valid: ' + rng if rng else ''})"
    return msg


def _schema_problems(instance: Any, schema: dict, prefix: list, params: dict[str, Param] | None = None) -> list[tuple[str, str]]:
    validator = jsonschema.Draft202012Validator(schema)
    problems = []
    for err in sorted(validator.iter_errors(instance), key=lambda e: list(map(str, e.absolute_path))):
        problems.append((json_path(prefix + list(err.absolute_path)), _describe_error(err, params)))
    return problems


@dataclass
class Scene:
    """A validated scene with defaults filled.

    data: the scene dict (paths absolute); source: file name or ``"<dict>"``;
    base_dir: folder relative paths were resolved against; registry: where
    its stage types were looked up.
    """

    data: dict
    source: str
    base_dir: Path
    registry: Registry
    #: for the scene of one body of a multi-body scene (:meth:`body_scenes`): its index and name
    body_index: int | None = None
    body_name: str | None = None

    @property
    def multibody(self) -> bool:
        """Whether the scene has a ``bodies`` list."""
        return self.data.get("bodies") is not None

    def body_scenes(self) -> list["Scene"]:
        """One scene per body, each the scene that body would be alone (the top-level keys and its own);
        ``[self]`` for a scene without ``bodies``. Their stage errors name ``$.bodies[i]``."""
        if not self.multibody:
            return [self]
        return [Scene(data=split_body(self.data, i), source=self.source, base_dir=self.base_dir,
                      registry=self.registry, body_index=i, body_name=b["name"])
                for i, b in enumerate(self.data["bodies"])]

    def json_path(self, dotted: str) -> str:
        """``$.<dotted>``, named inside the body for a body's scene and a body key (``$.bodies[1].materials``)."""
        if self.body_index is not None and _dotted(dotted)[0] in BODY_KEYS:
            return f"$.bodies[{self.body_index}].{dotted}"
        return f"$.{dotted}"

    def selections(self) -> Iterator[tuple[str, Slot, dict]]:
        """``(json_path, slot, stage_config)`` for every stage the scene selects (every body's too)."""
        for slot in SLOTS:
            value = _get(self.data, slot.path)
            if value is None:
                continue
            if slot.many:
                for i, cfg in enumerate(value):
                    yield f"{self.json_path(slot.path)}[{i}]", slot, cfg
            else:
                yield self.json_path(slot.path), slot, value
        if self.multibody:
            for body in self.body_scenes():
                for path, slot, cfg in body.selections():
                    if path.startswith("$.bodies["):
                        yield path, slot, cfg

    def stage_class(self, slot_path: str, index: int | None = None) -> type[Stage]:
        slot = _slot(slot_path)
        cfg = _get(self.data, slot.path)
        if cfg is None:
            raise SceneError(self.source, [(f"$.{slot.path}", f"the scene has no {slot.path} ({slot.doc})")])
        if slot.many:
            cfg = cfg[index or 0]
        return self.registry.get(slot.kind, cfg["type"])

    def stage(self, slot_path: str, index: int | None = None) -> Stage:
        """The instantiated stage of a slot (``index`` for list slots); raises
        NotAvailableError for a stage that does not run yet."""
        slot = _slot(slot_path)
        cfg = _get(self.data, slot.path)
        if cfg is None:
            raise SceneError(self.source, [(self.json_path(slot.path), f"the scene has no {slot.path} ({slot.doc})"
                                            + ("; it has bodies, each with its own" if self.multibody and
                                               _dotted(slot.path)[0] in BODY_KEYS else ""))])
        where = f"{self.source}: {self.json_path(slot.path)}"
        if slot.many:
            cfg = cfg[index or 0]
            where += f"[{index or 0}]"
        cls = self.registry.get(slot.kind, cfg["type"])
        cls.require_available(where)
        stage = cls.from_config(cfg)
        if slot.kind == "geometry":  # the model's declared unit is checked against the scene's
            stage.scene_length_unit = self.get("length_unit")
        return stage

    def stages(self, slot_path: str) -> list[Stage]:
        """Every stage of a list slot, instantiated."""
        slot = _slot(slot_path)
        return [self.stage(slot.path, i) for i in range(len(_get(self.data, slot.path) or []))]

    def unavailable(self) -> list[tuple[str, type[Stage]]]:
        """``(json_path, class)`` of every selected stage that does not run yet."""
        out = []
        for path, slot, cfg in self.selections():
            cls = self.registry.get(slot.kind, cfg["type"])
            if not cls.available:
                out.append((path, cls))
        return out

    @contextmanager
    def naming_errors(self) -> Iterator[None]:
        """Within this block every :class:`SmemError` (a stage's: pins, materials, loads, generators, preflight)
        names the scene file: ``scene.json: $.loads[0]: ...``. The error keeps its class; one that already
        names the file is left as it is."""
        try:
            yield
        except SmemError as exc:
            text = str(exc)
            if self.source != "<dict>" and not text.startswith(f"{self.source}:"):
                exc.args = (f"{self.source}: {text}",)
            raise

    def get(self, dotted: str, default: Any = None) -> Any:
        """A value by dotted path, e.g. ``scene.get("kinematics.order")``."""
        return _get(self.data, dotted, default)


#: a JSON path that starts with a body key (renamed inside the body by :meth:`Scene.naming_errors`)
_BODY_PATH = re.compile(r"(?<![\w\]])\$\.(?=(?:" + "|".join(BODY_KEYS) + r")\b)")


def _slot(path: str) -> Slot:
    for slot in SLOTS:
        if slot.path == path:
            return slot
    raise KeyError(f"no scene slot {path!r}; slots: {', '.join(s.path for s in SLOTS)}")


#: the largest scene file read [bytes]
MAX_SCENE_BYTES = 64 * 2 ** 20


def file_kind(path: Path) -> str:
    """``"a directory"``, ``"a FIFO (named pipe)"``, ``"a device"``, ... for a path that is not a regular file
    (found by ``stat``, which never opens it, so a FIFO or a device cannot block)."""
    import stat

    mode = path.stat().st_mode
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _read(source: str | Path | dict) -> tuple[dict, str, Path]:
    if not isinstance(source, (str, Path)):
        return copy.deepcopy(source), "<dict>", Path.cwd()
    path = Path(source)
    name = str(path)
    if path.exists() and not path.is_file():
        raise SceneError(name, [("", f"is {file_kind(path)}, not a scene file (a JSON file)")])
    if path.is_file() and path.stat().st_size > MAX_SCENE_BYTES:
        raise SceneError(name, [("", f"the scene file has {path.stat().st_size} bytes; a scene file is at most "
                                     f"{MAX_SCENE_BYTES // 2 ** 20} MiB of JSON (models go in model files)")])
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(name, [("", "scene file not found")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(name, [("", f"cannot read the scene file: {exc}")]) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SceneError(name, [("", f"malformed JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}")]) from None
    return data, name, path.resolve().parent


def non_finite(data: Any, prefix: list | None = None) -> list[tuple[str, str]]:
    """``(json_path, message)`` of every NaN, Infinity or -Infinity anywhere in ``data``.

    Python's json reads these tokens as floats, and JSON schema's range checks
    pass NaN (every comparison with it is false), so they are looked for here,
    in every section and stage, before any schema is applied.
    """
    out: list[tuple[str, str]] = []
    stack = [(list(prefix or []), data)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, float) and not math.isfinite(value):
            text = "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
            out.append((json_path(path), f"{text} is not allowed: every number in a scene must be finite "
                                         "(a non-finite number is not valid here)"))
        elif isinstance(value, dict):
            stack += [(path + [k], v) for k, v in value.items()]
        elif isinstance(value, (list, tuple)):
            stack += [(path + [i], v) for i, v in enumerate(value)]
    return sorted(out)


def validate(data: Any, source: str, registry: Registry, base_dir: Path | None = None) -> list[tuple[str, str]]:
    """Every problem of a raw scene dict, as ``(json_path, message)``; empty when valid.

    A scene with ``bodies`` is validated body by body: each body as the scene it would be alone (the
    top-level keys plus the body's), its problems named ``$.bodies[i]...``; problems of the shared
    top-level keys are named once."""
    if not isinstance(data, dict):
        return [("$", f"a scene is a JSON object, not {type(data).__name__}")]
    bad_numbers = non_finite(data)
    if bad_numbers:
        # the schema messages about the same values would only repeat them less clearly
        return bad_numbers
    if data.get("bodies") is not None:
        return _validate_bodies(data, source, registry, base_dir)
    return _validate_one(data, registry, base_dir)


def body_names(bodies: list) -> list[str]:
    """The names of a ``bodies`` list: each body's ``name``, else ``body<i>``."""
    return [b.get("name") or f"body{i}" if isinstance(b, dict) else f"body{i}" for i, b in enumerate(bodies)]


def split_body(data: dict, i: int) -> dict:
    """The scene body ``i`` of a multi-body scene would be alone: the top-level keys and the body's own."""
    top = {k: v for k, v in data.items() if k != "bodies" and k not in BODY_KEYS}
    body = data["bodies"][i]
    return {**top, **{k: v for k, v in body.items() if k in BODY_KEYS}}


def _validate_bodies(data: dict, source: str, registry: Registry, base_dir: Path | None) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    bodies = data["bodies"]
    for key in BODY_KEYS:
        if key in data:
            problems.append((f"$.{key}", f"a scene with bodies gives {key} per body (in $.bodies[i].{key}), not at the "
                                         "top level; move it into the bodies it applies to"))
    if not isinstance(bodies, list) or not bodies:
        return problems + [("$.bodies", "must be a non-empty list of bodies, each an object with at least a "
                                        f"geometry (keys: {', '.join(('name',) + BODY_KEYS)})")]
    shared: list[tuple[str, str]] = []
    names = body_names(bodies)
    for i, body in enumerate(bodies):
        at = f"$.bodies[{i}]"
        if not isinstance(body, dict):
            problems.append((at, f"must be an object with a geometry (keys: {', '.join(('name',) + BODY_KEYS)})"))
            continue
        allowed = set(BODY_KEYS) | set(BODY_PARAMS)
        for key in sorted(set(body) - allowed):
            where = "it is a top-level key that applies to every body" if key in section_keys("") else "unknown key"
            problems.append((f"{at}.{key}", f"{where} ({key!r}); valid keys of a body: {', '.join(sorted(allowed))}"))
        for key, p in BODY_PARAMS.items():
            if key in body:
                problems += [(path, _describe_error_for_param(msg, p))
                             for path, msg in _schema_problems(body[key], p.json_schema(), ["bodies", i, key])]
        if names[i] in names[:i]:
            problems.append((f"{at}.name", f"{names[i]!r} names another body too ($.bodies[{names.index(names[i])}]); "
                                           "give every body its own name"))
        for path, msg in _validate_one(split_body(data, i), registry, base_dir):
            head = path[2:].split(".")[0].split("[")[0]
            if head in BODY_KEYS:
                problems.append((at + path[1:], msg))
            elif (path, msg) not in shared:
                shared.append((path, msg))
    for key, what, choices in (("error", "error terms", "blend, own or kernel"),
                               ("surface", "surfaces", "map or control_points")):
        if problems or shared or key in (data.get("coupling") or {}):
            continue
        # the coupling is one for the scene: the bodies' formulations must agree on its defaults
        chosen = [apply_formulation(split_body(data, i))["coupling"][key] for i in range(len(bodies))]
        if len(set(chosen)) > 1:
            shared.append((f"$.coupling.{key}", f"the bodies' kinematics.formulation ask for different {what} ("
                           + ", ".join(f"{n}: {e}" for n, e in zip(names, chosen))
                           + f"); set coupling.{key} ({choices}) for all bodies"))
    return problems + shared


def _validate_one(data: dict, registry: Registry, base_dir: Path | None) -> list[tuple[str, str]]:
    """The problems of a one-body scene (no ``bodies``), or of one body's scene."""
    problems: list[tuple[str, str]] = []
    # sections: known keys only, plain parameters by their schema
    for section, params in SECTIONS.items():
        value = data if section == "" else _get(data, section)
        if value is None:
            continue
        prefix = _dotted(section)
        if not isinstance(value, dict):
            problems.append((json_path(prefix), f"must be an object ({', '.join(section_keys(section))})"))
            continue
        allowed = section_keys(section)
        for key in sorted(set(value) - set(allowed)):
            problems.append((json_path(prefix + [key]), f"unknown key {key!r}; valid keys here: {', '.join(sorted(allowed))}"))
        for key, p in params.items():
            if key in value:
                problems += [
                    (path, _describe_error_for_param(msg, p))
                    for path, msg in _schema_problems(value[key], p.json_schema(), prefix + [key])
                ]
    # stage slots: a known type, then that type's strict schema
    for slot in SLOTS:
        value = _get(data, slot.path)
        prefix = _dotted(slot.path)
        if value is None:
            if slot.required:
                problems.append((json_path(prefix), f"is required: {slot.doc}; registered types: {', '.join(registry.types(slot.kind))}"))
            elif slot.default is not None:
                for d in (slot.default if slot.many else [slot.default]):
                    if d["type"] not in registry.types(slot.kind):
                        problems.append((
                            json_path(prefix),
                            f"is not given and its default {slot.kind} type {d['type']!r} is not registered "
                            f"(a blocked plugin?); registered types: {', '.join(registry.types(slot.kind)) or 'none'}",
                        ))
            continue
        items = value if slot.many else [value]
        if slot.many and not isinstance(value, list):
            problems.append((json_path(prefix), f"must be a list of {slot.kind} objects"))
            continue
        for i, cfg in enumerate(items):
            where = prefix + [i] if slot.many else prefix
            problems += _stage_problems(cfg, where, slot, registry, base_dir)
    return problems


def _describe_error_for_param(msg: str, p: Param) -> str:
    unit = f" [{p.unit}]" if p.unit else ""
    rng = p.describe_range()
    return f"{msg} ({p.doc}{unit}{'; valid: ' + rng if rng else ''})"


def _stage_problems(cfg: Any, where: list, slot: Slot, registry: Registry, base_dir: Path | None) -> list[tuple[str, str]]:
    types = registry.types(slot.kind)
    if not isinstance(cfg, dict) or not isinstance(cfg.get("type"), str):
        return [(json_path(where), f'must be an object with a "type": one of {", ".join(types)}')]
    name = cfg["type"]
    if name not in types:
        return [(json_path(where + ["type"]), f"unknown {slot.kind} type {name!r}; registered types: {', '.join(types)}")]
    cls = registry.get(slot.kind, name)
    problems = _schema_problems(cfg, cls.schema(), where, cls.params)
    if not problems and base_dir is not None:
        for key, p in cls.params.items():
            if p.kind == "path" and key in cfg:
                resolved = (base_dir / cfg[key]).resolve()
                if not resolved.exists():
                    problems.append((json_path(where + [key]), f"file not found: {resolved}"))
                elif not resolved.is_file():
                    problems.append((json_path(where + [key]), f"{resolved} is {file_kind(resolved)}, not a "
                                                               "model file; give the path of a file"))
    return problems


def fill(data: dict, registry: Registry, base_dir: Path) -> dict:
    """A copy of a valid scene with defaults filled and relative paths made absolute (every body's too;
    a scene without bodies gets no ``bodies`` key)."""
    if data.get("bodies") is None:
        out = _fill_one({k: v for k, v in data.items() if k != "bodies"}, registry, base_dir)
        out.pop("bodies", None)
        return out
    subs = [_fill_one(split_body(data, i), registry, base_dir) for i in range(len(data["bodies"]))]
    out = {k: v for k, v in subs[0].items() if k not in BODY_KEYS}
    names = body_names(data["bodies"])
    out["bodies"] = [{"name": names[i], **{k: v for k, v in sub.items() if k in BODY_KEYS}} for i, sub in enumerate(subs)]
    return out


def _fill_one(data: dict, registry: Registry, base_dir: Path) -> dict:
    out = apply_formulation(data)
    for section, params in SECTIONS.items():
        if section == "":
            out.update(fill_defaults(params, out))
        else:
            _set(out, section, fill_defaults(params, _get(out, section) or {}))
    for slot in SLOTS:
        value = _get(out, slot.path)
        if value is None:
            if slot.default is not None:
                value = copy.deepcopy(slot.default)
            elif slot.many:
                value = []
            else:
                continue
        items = value if slot.many else [value]
        filled = []
        for cfg in items:
            cls = registry.get(slot.kind, cfg["type"])
            params = fill_defaults(cls.params, {k: v for k, v in cfg.items() if k != "type"})
            for key, p in cls.params.items():
                if p.kind == "path" and isinstance(params.get(key), str):
                    params[key] = str((base_dir / params[key]).resolve())
            filled.append({"type": cfg["type"], **params})
        _set(out, slot.path, filled if slot.many else filled[0])
    return out


def load_scene(source: str | Path | dict | Scene, registry: Registry | None = None) -> Scene:
    """Read, validate strictly, fill defaults and resolve paths.

    source: a scene file path, a dict (relative paths then resolve against the
    current folder), or an already loaded Scene (returned as is).
    """
    if isinstance(source, Scene):
        return source
    if registry is None:
        from .plugin_host import get_registry

        registry = get_registry()
    data, name, base_dir = _read(source)
    problems = validate(data, name, registry, base_dir)
    if problems:
        raise SceneError(name, problems)
    return Scene(data=fill(data, registry, base_dir), source=name, base_dir=base_dir, registry=registry)
