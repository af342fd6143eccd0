"""JSON documents of the package: schema validation, reading, atomic writing.

Every error is a ``ValueError`` that names the source (a file) and, for schema errors,
the JSON path of the offending field.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from functools import lru_cache
from pathlib import Path

__all__ = ["atomic_write_json", "parse_json", "read_json", "validate_document"]


def parse_json(text: str, source: str) -> object:
    """``json.loads`` with an error that names ``source`` and the position."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{source}: not valid JSON ({error.msg} at line {error.lineno}, column {error.colno})") \
            from None
    except (ValueError, RecursionError) as error:  # integers of over 4300 digits; absurdly deep nesting
        raise ValueError(f"{source}: not a usable JSON document ({type(error).__name__}: {str(error)[:120]})") \
            from None


def read_json(path: str | os.PathLike) -> object:
    """The parsed JSON of a file; unreadable files and bad JSON give one clear error."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        raise ValueError(f"{path}: cannot read ({error.strerror})") from None
    return parse_json(text, str(path))


@lru_cache(maxsize=None)
def _validator(name: str):
    import jsonschema
    from msg_schemas import load_schema
    schema = load_schema(name)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def validate_document(document: object, schema: str, source: str) -> None:
    """Raise ``ValueError`` naming ``source`` and the JSON path of the first error."""
    errors = sorted(_validator(schema).iter_errors(document), key=lambda e: list(e.absolute_path))
    if errors:
        first = errors[0]
        more = f" (and {len(errors) - 1} more errors)" if len(errors) > 1 else ""
        raise ValueError(f"{source}: {first.json_path}: {first.message}{more}")
    bad = _first_non_finite(document)
    if bad is not None:
        raise ValueError(f"{source}: {bad}: not a finite number")


_LARGEST_FLOAT = sys.float_info.max


def _first_non_finite(node: object, path: str = "$") -> str | None:
    """JSON path of the first NaN or infinity (Python's json accepts them)."""
    if isinstance(node, float) and not math.isfinite(node):
        return path
    if isinstance(node, int) and not isinstance(node, bool) and abs(node) > _LARGEST_FLOAT:
        return path  # parsed exactly, but it has no float value
    if isinstance(node, dict):
        items = ((f"{path}.{k}", v) for k, v in node.items())
    elif isinstance(node, list):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(node))
    else:
        return None
    return next((bad for p, v in items if (bad := _first_non_finite(v, p)) is not None), None)


def atomic_write_json(path: str | os.PathLike, document: dict, exclusive: bool = False) -> Path:
    """Write JSON to ``path`` atomically: a temporary file in the same folder, fsync, rename.

    A crash leaves either the old file or the new one, never half a file. ``exclusive``
    never replaces an existing file: it raises ``FileExistsError`` instead (a hard link
    either creates the name or fails, atomically).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            json.dump(document, stream, indent=1, allow_nan=False)
            stream.write("\n")
            stream.flush()
            os.fsync(stream.fileno())
        if exclusive:
            os.link(temporary, target)
            os.unlink(temporary)
        else:
            os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    directory = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(directory)  # make the rename itself durable
    finally:
        os.close(directory)
    return target
