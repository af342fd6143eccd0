"""The task context ``s`` (eq. 4-5) as named components of object poses.

A context component is named ``"<object>.<field>"``, e.g. ``"plate.x"``: the field of the
pose of the object ``<object>`` (in ``panda_link0``, as the ``/<object>/pose`` topics give
it). The context of a skill is a list of such names, e.g. ``["plate.x", "plate.y"]``; the
recorder stores the values with each demonstration, the model document keeps the names
(``context_names``) and the controller reads the same components live.

Decision: the fields are the position's ``x``, ``y``, ``z`` (m) only. An orientation angle
(e.g. a yaw) wraps at +-pi, which a Gaussian over ``s`` cannot represent (two plates at
+179 and -179 degrees would be a full turn apart); an object's orientation enters a skill
through its task frame instead (eq. 6), which handles rotations properly.
"""

from __future__ import annotations

import re
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from kp_promp.transforms import Pose

__all__ = ["CONTEXT_FIELDS", "context_objects", "context_problem", "context_values", "parse_context_names"]

#: The pose fields a context component may name, and their index in the position.
CONTEXT_FIELDS = {"x": 0, "y": 1, "z": 2}
_OBJECT_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def parse_context_names(names: Sequence[str]) -> tuple[tuple[str, str], ...]:
    """``(object, field)`` per component; refuses malformed, unknown or repeated ones (ValueError).

    Parameters
    ----------
    names : sequence of str
        E.g. ``["plate.x", "plate.y"]``.
    """
    parsed = []
    for name in names:
        if not isinstance(name, str) or name.count(".") != 1:
            raise ValueError(f"context component {name!r}: expected '<object>.<field>', e.g. 'plate.x'")
        obj, field = name.split(".")
        if not _OBJECT_NAME.fullmatch(obj):
            raise ValueError(f"context component {name!r}: {obj!r} is not an object name ([A-Za-z_][A-Za-z0-9_]*)")
        if field not in CONTEXT_FIELDS:
            raise ValueError(f"context component {name!r}: unknown field {field!r} (known: "
                             f"{', '.join(CONTEXT_FIELDS)}; orientations enter through task frames)")
        parsed.append((obj, field))
    if len(set(parsed)) != len(parsed):
        raise ValueError(f"context: a component is named twice in {list(names)}")
    return tuple(parsed)


def context_problem(names: Sequence[str]) -> str | None:
    """Why ``names`` is not a list of context components (None: it is), for parameter checks."""
    try:
        parse_context_names(names)
    except ValueError as error:
        return str(error)
    return None


def context_objects(names: Sequence[str]) -> tuple[str, ...]:
    """The objects the components read, each once, in order of first mention."""
    return tuple(dict.fromkeys(obj for obj, _ in parse_context_names(names)))


def context_values(names: Sequence[str], poses: Mapping[str, Pose]) -> NDArray:
    """The context ``s`` (m,) from the objects' poses; refuses a missing pose or a non-finite value.

    Parameters
    ----------
    names : sequence of str
        The components (:func:`parse_context_names`).
    poses : mapping of str to Pose
        Object name -> pose in the base frame.
    """
    values = []
    for obj, field in parse_context_names(names):
        if obj not in poses:
            raise ValueError(f"context: no pose of {obj!r} (needed for {obj}.{field})")
        value = float(np.asarray(poses[obj].position, dtype=float)[CONTEXT_FIELDS[field]])
        if not np.isfinite(value):
            raise ValueError(f"context: {obj}.{field} is not finite ({value})")
        values.append(value)
    return np.array(values)
