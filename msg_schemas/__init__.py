"""Schemas of the documents and messages kp_promp writes (package data)."""

from importlib import resources
import json

__all__ = ["load_schema", "schema_text"]


def schema_text(name: str) -> str:
    """Text of the file ``name`` in this folder (a JSON schema or a ros2msg text)."""
    return resources.files(__name__).joinpath(name).read_text(encoding="utf-8")


def load_schema(name: str) -> dict:
    """The JSON schema ``<name>.schema.json`` as a dict."""
    return json.loads(schema_text(f"{name}.schema.json"))
