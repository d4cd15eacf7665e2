"""The assembled scene JSON schema, and docs/scene.md generated from it.

Both come from the registry (every stage's declared parameters) and
:mod:`smem_core.scene_spec`, so they cannot drift from what the validator checks.
"""
from __future__ import annotations

import json

from .params import Param, object_schema
from .registry import Registry
from .scene_spec import BODY_KEYS, BODY_PARAMS, SECTION_DOCS, SECTIONS, SLOTS


def scene_schema(registry: Registry) -> dict:
    """One JSON schema (draft 2020-12) of a whole scene, for editors and other tools."""
    defs: dict[str, dict] = {}
    for e in registry.entries():
        defs[f"{e.kind}.{e.type}"] = e.cls.schema()

    def slot_schema(kind: str) -> dict:
        return {"oneOf": [{"$ref": f"#/$defs/{kind}.{t}"} for t in registry.types(kind)]}

    root: dict = object_schema(SECTIONS[""])
    root.update({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "smem scene", "$defs": defs})

    def node(section: str) -> dict:
        return root if section == "" else _section_node(root, section)

    for section in SECTIONS:
        if section:
            parent, _, key = section.rpartition(".")
            node(parent)["properties"][key] = dict(object_schema(SECTIONS[section]), description=SECTION_DOCS[section])
    for slot in SLOTS:
        parent, _, key = slot.path.rpartition(".")
        sch = slot_schema(slot.kind)
        if slot.many:
            sch = {"type": "array", "items": sch}
        sch["description"] = slot.doc
        node(parent)["properties"][key] = sch
        if slot.required:
            node(parent).setdefault("required", []).append(key)
    # a scene has a geometry, or bodies each with their own (and then none of the body keys at the top level)
    props = root["properties"]
    body = {"type": "object", "additionalProperties": False, "required": ["geometry"],
            "properties": {**object_schema(BODY_PARAMS)["properties"], **{k: props[k] for k in BODY_KEYS}}}
    props["bodies"] = dict(props["bodies"], items=body)
    root["required"] = [k for k in root.get("required", []) if k != "geometry"]
    if not root["required"]:
        del root["required"]
    root["oneOf"] = [{"required": ["geometry"], "not": {"required": ["bodies"]}},
                     {"required": ["bodies"], "not": {"anyOf": [{"required": [k]} for k in BODY_KEYS]}}]
    return root


def _section_node(root: dict, section: str) -> dict:
    cur = root
    for key in section.split("."):
        cur = cur["properties"][key]
    return cur


def _fmt_default(p: Param) -> str:
    return "required" if p.required else f"`{json.dumps(p.default)}`"


def _param_rows(params: dict[str, Param]) -> list[str]:
    rows = ["| key | kind | unit | default | valid | meaning |", "|---|---|---|---|---|---|"]
    for name, p in params.items():
        rows.append(
            f"| `{name}` | {p.kind} | {p.unit or ''} | {_fmt_default(p)} | {p.describe_range()} | {p.doc.replace('|', '/')} |"
        )
    return rows


def scene_markdown(registry: Registry) -> str:
    """docs/scene.md: every scene key, section and registered stage with its parameters."""
    out = [
        "# Scene reference",
        "",
        "Generated from the built-in stages by `SMEM_DISABLE_PLUGIN_AUTOLOAD=1 smem schema --markdown > docs/scene.md`;",
        "do not edit by hand",
        "(a test checks that this file is current).",
        "",
        "A scene is a JSON object. Every stage is `{\"type\": \"<registered name>\", ...parameters}`.",
        "Unknown keys, wrong types and out-of-range values are errors; missing optional keys take",
        "the defaults below. Relative paths resolve against the scene file's folder.",
        "",
        "## Sections and plain keys",
        "",
    ]
    for section, params in SECTIONS.items():
        title = "top level" if section == "" else f"`{section}`"
        out += [f"### {title}", "", SECTION_DOCS[section].capitalize() + ".", ""]
        out += _param_rows(params) + [""]
    out += ["### `bodies[i]`", "", "One body of a multi-body scene: its own " + ", ".join(f"`{k}`" for k in BODY_KEYS)
            + " (as at the top level, where they are then refused), and:", ""]
    out += _param_rows(BODY_PARAMS) + [""]
    out += ["## Stage slots", "", "| slot | kind | list | default | meaning |", "|---|---|---|---|---|"]
    for slot in SLOTS:
        default = "required" if slot.required else (f"`{json.dumps(slot.default)}`" if slot.default else "absent")
        out.append(f"| `{slot.path}` | {slot.kind} | {'yes' if slot.many else 'no'} | {default} | {slot.doc} |")
    out.append("")
    for slot in SLOTS:
        out += [f"## `{slot.path}` — {slot.kind} stages", ""]
        for e in registry.entries(slot.kind):
            note = "" if e.cls.available else " *(not available yet: " + e.cls.pending_reason + ")*"
            out += [f"### `{e.type}`{note}", "", (e.cls.doc() or "").rstrip(".") + f". Provided by `{e.plugin}`.", ""]
            if e.cls.params:
                out += _param_rows(e.cls.params) + [""]
            else:
                out += ["No parameters besides `type`.", ""]
    return "\n".join(out).rstrip() + "\n"
