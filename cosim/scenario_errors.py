"""How a scenario's validation errors read: one line per error, naming the file, the key as a
user writes it (``gbas.threats[0].satellite``), the value and what is allowed, with "did you
mean" for a misspelt key and where a key moved to."""

from __future__ import annotations

import difflib
from typing import Any, get_args

from pydantic import BaseModel

from cosim.scenario_threats import THREAT_KINDS


def _union_models(ann: Any) -> list[type[BaseModel]]:
    """The pydantic models an annotation holds (``X``, ``list[X]``, ``X | None``, a tagged union)."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return [ann]
    return [m for a in get_args(ann) for m in _union_models(a)]


def _locate(root: type[BaseModel], loc: tuple[Any, ...]) -> tuple[type[BaseModel] | None, str]:
    """The model that holds the field at ``loc`` and the field's path as a user writes it.

    A tagged union (``[[gbas.threats]]`` by ``kind``) puts its tag in ``loc``; the tag picks the
    model and is left out of the path.
    """
    model: Any = root
    parts: list[str] = []
    candidates: list[type[BaseModel]] = []
    for i, part in enumerate(loc):
        if isinstance(part, int):
            parts.append(f"[{part}]")
            continue
        tagged = [m for m in candidates if _tag_of(m) == part]
        if tagged:
            model, candidates = tagged[0], []
            continue
        parts.append(f".{part}" if parts else str(part))
        if i == len(loc) - 1:
            break
        field = model.model_fields.get(part) if model is not None else None
        candidates = _union_models(field.annotation) if field is not None else []
        model = candidates[0] if len(candidates) == 1 else None
    return model, "".join(parts)


def _tag_of(model: type[BaseModel]) -> Any:
    field = model.model_fields.get("kind")
    args = get_args(field.annotation) if field is not None else ()
    return args[0] if len(args) == 1 else None


# [aircraft] keys that moved to the aircraft's installation.toml
_MOVED_TO_INSTALLATION = {
    "approach_speed_kcas": "[aircraft.installation.approach] speed_kcas",
    "flaps_norm": "[aircraft.installation.approach] flaps_norm",
    "gear_down": "[aircraft.installation.approach] gear_down",
    "stall_alpha_deg": "[aircraft.installation.approach] stall_alpha_deg",
    "flare_height_m": "[aircraft.installation.approach] flare_height_m",
    "gnss_antenna_b_m": "[aircraft.installation.gnss_antenna] location_in (structural frame)",
}


def _format_error(root: type[BaseModel], source: str, err: dict[str, Any]) -> str:
    loc = tuple(err["loc"])
    model, path = _locate(root, loc)
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden" and loc[:1] == ("aircraft",) and len(loc) == 2:
        moved = _MOVED_TO_INSTALLATION.get(str(loc[-1]))
        if moved is not None:
            return (
                f"{source}: '{path}' is the aircraft's now (aircraft/<model>/installation.toml); "
                f"a scenario overrides it as {moved}"
            )
    if err["type"] == "extra_forbidden":
        valid = sorted(model.model_fields) if model is not None else []
        near = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        hint = f"; did you mean '{near[0]}'?" if near else ""
        return f"{source}: unknown key '{path}'{hint} Valid keys here: {', '.join(valid)}"
    if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
        kind = err.get("input", {}).get("kind") if isinstance(err.get("input"), dict) else None
        shown = "missing" if kind is None else f"= {kind!r}"
        return f"{source}: {path}.kind {shown}: allowed {', '.join(map(repr, THREAT_KINDS))}"
    value = err.get("input")
    shown = "" if isinstance(value, dict) else f" = {value!r}"
    return f"{source}: {path}{shown}: {msg}" if path else f"{source}: {msg}"


def _misspelt_required(root: type[BaseModel], errors: list[dict[str, Any]]) -> set[tuple[Any, ...]]:
    """Locations of 'field required' errors whose key is present under a misspelt name."""
    out = set()
    for e in errors:
        if e["type"] != "extra_forbidden":
            continue
        loc = tuple(e["loc"])
        model, _ = _locate(root, loc)
        valid = sorted(model.model_fields) if model is not None else []
        for near in difflib.get_close_matches(str(loc[-1]), valid, n=1):
            out.add((*loc[:-1], near))
    return out


def error_lines(root: type[BaseModel], source: str, errors: list[dict[str, Any]]) -> list[str]:
    """The lines of pydantic's ``errors`` validating ``root`` (the scenario model) from ``source``;
    a missing key whose misspelling is already reported is left out."""
    implied = _misspelt_required(root, errors)  # "did you mean" already names the missing key
    return [
        _format_error(root, source, e)
        for e in errors
        if not (e["type"] == "missing" and tuple(e["loc"]) in implied)
    ]
