"""``KEY=VALUE`` overrides of settings, as the CLI's ``--set`` and the benchmarks take them."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from thermorust.errors import UserInputError


def parse_overrides(items: Sequence[str] | None, option: str = "--set") -> dict[str, Any]:
    """``["beta=1e-4", "solver.method=\\"clarabel\\"", "constraint_steps=[1,5,20]"]`` -> a dict.

    The value is JSON where it parses as JSON, else the plain string; a dotted key sets a key of
    a sub-table (``solver.max_iter=50`` -> ``{"solver": {"max_iter": 50}}``).
    """
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise UserInputError(f"{option} {item!r} must look like KEY=VALUE (e.g. {option} beta=1e-4)")
        key, text = (part.strip() for part in item.split("=", 1))
        if not key or any(not part for part in key.split(".")):
            raise UserInputError(f"{option} {item!r}: the key {key!r} is empty or has an empty part")
        try:
            value: Any = json.loads(text)
        except json.JSONDecodeError:
            value = text
        table = out
        *parents, leaf = key.split(".")
        for part in parents:
            nested = table.setdefault(part, {})
            if not isinstance(nested, dict):
                raise UserInputError(f"{option} {item!r}: {part!r} was already set to a value, not a table")
            table = nested
        table[leaf] = value
    return out
