"""Constructor arguments that place bodies on every reset, and the twin's ``env_args`` from them.

robomimic's ``env_args`` hold the keyword arguments an environment was built with. Every tool
that replays or regenerates a dataset (robomimic's ``playback_dataset.py``, MimicGen's
``generate_dataset``) builds the environment from them and resets it into a demo's
``model_file`` (``reset_from_xml_string``). Almost every placement lives in ``model_file`` and
survives that reset, but a few environments move bodies back to where a constructor argument
says in ``_reset_internal``, on every reset, an XML reset included: robosuite 1.4.1's
PickPlace (and its subclasses PickPlaceCan/Milk/Bread/Cereal/Single, and MimicGen's
PickPlace_D0) puts body ``bin1`` at ``bin1_pos`` and ``bin2`` at ``bin2_pos``. A twin whose
``model_file`` has the bins at their reflections but whose ``env_args`` are the source's would
be reset among the source's bins (its can inside one of them). So the twin's ``env_args`` get
these arguments at the bodies' places in the twin's own ``model_file``
(:func:`placement_values`, :func:`with_placements`), which is where such a reset must put them.

:data:`RESET_PLACEMENTS` is data, by env-name prefix, audited against robosuite 1.4.1 and
MimicGen's environments: each supported environment built, every top-level body of its
``model_file`` moved, ``reset_from_xml_string``: only PickPlace's bins went back. The other
placement arguments (``table_offset``, placement samplers' ``x_range``/``y_range``/``z_rotation``,
Door's and the fixtures' placements, Square_D1's peg) act when the model is built or under a
non-deterministic reset only, so ``model_file`` carries them. No robosuite import.

:data:`UNMIRRORED_SUCCESS` names success checks that read Python-side state no constructor
argument mirrors (what ``inspect``, the provenance and docs/tasks.md say about them).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.scene.xml_edit import TAG, get_attr, vector_attr

__all__ = ["ResetPlacement", "RESET_PLACEMENTS", "UNMIRRORED_SUCCESS", "placements_for", "success_note",
           "top_level_body_positions", "placement_values", "check_same_placements", "with_placements",
           "mirrored_kwargs"]


@dataclass(frozen=True)
class ResetPlacement:
    """Constructor argument ``kwarg`` puts top-level body ``body`` at its value on every reset
    (``kind`` "point": the body's ``pos`` in the world frame)."""

    kwarg: str
    body: str
    kind: str = "point"


#: env-name prefix -> the constructor arguments its ``_reset_internal`` re-applies to bodies
RESET_PLACEMENTS: dict[str, tuple[ResetPlacement, ...]] = {
    "PickPlace": (ResetPlacement("bin1_pos", "bin1"), ResetPlacement("bin2_pos", "bin2")),
}

#: env-name prefix -> why robosuite's own success check of a twin is not the mirrored task's
UNMIRRORED_SUCCESS: dict[str, str] = {
    "PickPlace": ("robosuite's success check (not_in_bin) gives each object the quadrant of bin2 its id says, "
                  "which the mirror maps onto another quadrant and no constructor argument moves: a twin built "
                  "from its env_args fails robosuite's own check (validate --replay judges it at its reflection)"),
}


def _by_prefix(table: Mapping[str, Any], env_name: str):
    """The entry of the longest prefix of ``env_name`` in ``table``, or None."""
    keys = sorted((k for k in table if str(env_name).startswith(k)), key=len, reverse=True)
    return table[keys[0]] if keys else None


def placements_for(env_name: str) -> tuple[ResetPlacement, ...]:
    """The reset placements of ``env_name`` (empty for most environments)."""
    return _by_prefix(RESET_PLACEMENTS, env_name) or ()


def success_note(env_name: str) -> str | None:
    """Why robosuite's success check of ``env_name``'s twins is not mirrored, or None."""
    return _by_prefix(UNMIRRORED_SUCCESS, env_name)


def top_level_body_positions(xml: str, names) -> dict[str, np.ndarray]:
    """``pos`` of the named children of ``<worldbody>`` in the MJCF text (those found)."""
    want, out, depth, inside = set(names), {}, 0, False
    for tok in TAG.finditer(xml):
        closing, tag = tok.group(1), tok.group(2)
        if tag == "worldbody":
            if closing:
                break
            inside, depth = not tok.group(4), 0
        elif inside and tag == "body":
            if closing:
                depth -= 1
                continue
            name = get_attr(tok.group(0), "name")
            if depth == 0 and name in want:
                out[name] = vector_attr(tok.group(0), "pos", [0.0, 0.0, 0.0])
                if len(out) == len(want):
                    break
            depth += 0 if tok.group(4) else 1
    return out


def placement_values(xml: str, placements: tuple[ResetPlacement, ...], *, file: str | None = None,
                     demo: str | None = None) -> dict[str, list[float]]:
    """Each placement argument's value for the scene ``xml``: its body's position there."""
    if not placements:
        return {}
    found = top_level_body_positions(xml, [p.body for p in placements])
    out = {}
    for p in placements:
        if p.body not in found:
            raise MirrorgenError(f"no top-level body {p.body!r} (placed by env_args {p.kwarg} on every reset)",
                                 file=file, demo=demo, key="model_file")
        out[p.kwarg] = [float(v) for v in found[p.body]]
    return out


def check_same_placements(first: dict[str, list[float]], values: dict[str, list[float]], *, first_demo: str,
                          file: str | None = None, demo: str | None = None, tol: float = 1e-9) -> None:
    """Every demo's reset placements equal the first's: ``env_args`` hold one value per file."""
    for kwarg, want in first.items():
        got = values.get(kwarg)
        if got is None or np.abs(np.asarray(got) - np.asarray(want)).max() > tol:
            raise MirrorgenError(f"env_kwargs {kwarg} places a body on every reset, and this demo's twin has it "
                                 f"at {got} where {first_demo}'s has it at {want}: env_args hold one value per file",
                                 file=file, demo=demo, key="env_args",
                                 hint="mirror demos with different places of that body into separate files")


def with_placements(env_args: Mapping[str, Any], values: Mapping[str, list[float]]) -> dict[str, Any]:
    """A copy of ``env_args`` whose ``env_kwargs`` hold ``values``."""
    out = copy.deepcopy(dict(env_args))
    kwargs = out.get("env_kwargs")
    out["env_kwargs"] = {**(kwargs if isinstance(kwargs, dict) else {}), **{k: list(v) for k, v in values.items()}}
    return out


def mirrored_kwargs(env_args: Mapping[str, Any], placements: tuple[ResetPlacement, ...],
                    source_values: Mapping[str, list[float]], twin_values: Mapping[str, list[float]]) -> dict:
    """What the provenance says about each mirrored argument: its body, from what (the source's
    ``env_args`` value, or where the source's reset put the body when they do not list it) to what."""
    kwargs = env_args.get("env_kwargs") if isinstance(env_args.get("env_kwargs"), dict) else {}
    out = {}
    for p in placements:
        listed = p.kwarg in kwargs
        out[p.kwarg] = {"body": p.body, "from": kwargs[p.kwarg] if listed else source_values[p.kwarg],
                        "from_where": "source env_args" if listed else
                        "source model_file (the source's env_args do not list it: robosuite's default)",
                        "to": twin_values[p.kwarg]}
    return out
