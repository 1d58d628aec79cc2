"""The websocket frame is defined once (``ecoheat_server/frame.py``): the committed schema is the
one generated from the models, and docs/wire-format.md names no frame field the schema lacks."""

import json
import re
from pathlib import Path

import jsonschema

from ecoheat_server.frame import frame_json_schema

DOCS = Path(__file__).resolve().parent.parent / "docs"
# backticked words of the websocket section that are not frame fields or values
NOT_FIELDS = {"corridor": "a scenario", "fallback": "a heating mode (the Names tables)",
              "loading": "a comfort status", "build_frame": "the builder"}


def _section() -> str:
    text = (DOCS / "wire-format.md").read_text(encoding="utf-8")
    return text[text.index("## Websocket"):text.index("### Client messages")]


def _names(schema: dict) -> tuple[set[str], set[str]]:
    """Every property name and every enum / const string value of the schema."""
    props, values = set(), set()

    def walk(node):
        if isinstance(node, dict):
            props.update(node.get("properties", {}))
            values.update(v for v in node.get("enum", ()) if isinstance(v, str))
            if isinstance(node.get("const"), str):
                values.add(node["const"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(schema)
    return props, values


def _resolve(schema: dict, path: str) -> bool:
    """``a.b`` / ``a[].b``: a path of properties from the frame down."""
    node = schema
    for part in path.split("."):
        many = part.endswith("[]")
        part = part.removesuffix("[]")
        while "$ref" in node or "anyOf" in node:
            node = schema["$defs"][node["$ref"].rsplit("/", 1)[1]] if "$ref" in node else \
                next(a for a in node["anyOf"] if a.get("type") != "null")
        if part not in node.get("properties", {}):
            return False
        node = node["properties"][part]
        if many:
            node = node.get("items", {})
    return True


def test_the_committed_schema_is_the_generated_one():
    committed = json.loads((DOCS / "frame.schema.json").read_text(encoding="utf-8"))
    assert committed == frame_json_schema(), \
        "docs/frame.schema.json is stale: python -m ecoheat_server.frame > docs/frame.schema.json"


def test_the_doc_names_no_field_the_schema_lacks():
    schema = frame_json_schema()
    props, values = _names(schema)
    words = re.findall(r"`([^`]+)`", _section())
    paths = [w for w in words if re.fullmatch(r"[a-z][a-z0-9_]*(\[\])?(\.[a-z][a-z0-9_]*(\[\])?)+", w)
             and w.split(".")[0].removesuffix("[]") in schema["properties"]]
    bare = [w for w in words if re.fullmatch(r"[a-z][a-z0-9_]*", w)]
    assert paths and bare  # the check sees the doc's names
    assert [p for p in paths if not _resolve(schema, p)] == []
    assert [w for w in bare if w not in props | values | set(NOT_FIELDS)] == []


def test_the_docs_example_is_a_valid_frame():
    example = _section().split("```json", 1)[1].split("```", 1)[0]
    frame = json.loads(example)
    v = jsonschema.Draft202012Validator(frame_json_schema())
    assert not sorted(v.iter_errors(frame), key=str)
    assert list(v.iter_errors({**frame, "speed_kph": 1.0}))  # a field the models lack is refused
