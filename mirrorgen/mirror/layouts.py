"""Which layout each structured low-dim key gets: derived from the data, checked against the table.

``obs/object`` and every low-dim key without a default rule (MimicGen's ``robot0_eef_pos_rel_pod``,
``piece_1_pos_rel_base``, ...) are identified from the first demo's ``model_file`` and
``states`` (:mod:`mirrorgen.scene.derived_layout`). Precedence, for ``obs/object``:

1. ``--object-layout FILE.json``: used as given, nothing derived;
2. the derived layout; where the shipped table (``mirrorgen/data/object_layouts.json``) also knows
   the env, both must mirror the first demo identically, or the run fails naming the slice;
3. without ``states`` nothing can be derived: the shipped table, as before.

The result is checked once more against the twin itself: each derived component, mirrored by the
rule of its kind, must equal the quantity it was matched to recomputed in the twin's own states
(so a rule that does not hold for this scene, e.g. a frame off its body's symmetry plane, is an
error here, not a wrong twin).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import h5py
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.scene.derived_layout import (LAG_NOTE, MATCH_TOL, SUBSTEP_NOTE, derive_layout, lagged, scene_candidates,
                                            two_arm_candidates)
from mirrorgen.scene.object_state import ObjectLayout, load_object_layout

OBJECT_KEY = "obs/object"
#: |mirrored by the rule - recomputed in the twin| allowed (float32 sensors)
TWIN_TOL = 1e-5


def derivable(path: str, ds: h5py.Dataset) -> bool:
    """A low-dim observation a layout can be derived for: ``(T, D)`` floats under obs/ or next_obs/."""
    return isinstance(ds, h5py.Dataset) and derivable_shape(path, ds.shape, ds.dtype)


def derivable_shape(path: str, shape, dtype) -> bool:
    shape = tuple(shape)
    return (path.startswith(("obs/", "next_obs/")) and len(shape) == 2 and np.dtype(dtype).kind == "f"
            and 0 < shape[1] <= 512)


def keys_to_derive(roles: dict[str, str]) -> list[str]:
    """The ``obs/`` paths whose role needs a layout (``next_obs/`` keys share theirs)."""
    out = {("obs/" + p[len("next_obs/"):]) if p.startswith("next_obs/") else p
           for p, r in roles.items() if r in ("object", "derived")}
    return sorted(out)


def shipped_layout(env_name: str) -> ObjectLayout | None:
    try:
        return load_object_layout(env_name)
    except MirrorgenError:
        return None


#: robosuite's default ``control_freq`` (Hz)
DEFAULT_CONTROL_FREQ = 20


def control_substeps(env_args: dict, model) -> int:
    """Physics steps in one control step: ``1 / control_freq`` over the model's timestep."""
    freq = float(env_args.get("env_kwargs", {}).get("control_freq", DEFAULT_CONTROL_FREQ))
    return max(1, int(round(1.0 / (freq * float(model.opt.timestep)))))


class _Candidates:
    """The scene's candidates for the first demo, as of its states and (computed when a key
    needs them) one physics step before them (:func:`scene_candidates`)."""

    def __init__(self, frames, ctx, env_args: dict):
        self.scene, self.ctx = frames.scene, ctx
        self.twin_model = frames.twin_model()
        self.substeps = control_substeps(env_args, self.scene.model)
        self._by_timing: dict[bool, list] = {}

    def __call__(self, substep_before: bool = False) -> list:
        if substep_before not in self._by_timing:
            self._by_timing[substep_before] = scene_candidates(self.scene, self.twin_model, self.ctx.states,
                                                               self.ctx.mirrored_states(), substep_before=substep_before)
        return self._by_timing[substep_before]


class _TwoArmCandidates:
    """:class:`_Candidates` of a two-arm scene (:func:`two_arm_candidates`: both robots left out but
    for the bodies held in their hands, displacements from each robot's grip site and between held
    bodies) for the first demo's ``states``."""

    def __init__(self, scene, states: np.ndarray, env_args: dict):
        self.scene, self.states = scene, np.asarray(states, dtype=np.float64)
        self.substeps = control_substeps(env_args, scene.model)
        self.twin_states = scene.mirror_states(self.states)
        held = {h.body_id for h in scene.held}  # the peg and the hole: quantities of their own
        self.robots = sorted((set(scene.arms[0].robot_body_ids) | set(scene.arms[1].robot_body_ids)) - held)
        self.held = [h.body for h in scene.held]
        self.grip_sites = [a.grip_site for a in scene.arms]
        self._by_timing: dict[bool, list] = {}

    def __call__(self, substep_before: bool = False) -> list:
        if substep_before not in self._by_timing:
            self._by_timing[substep_before] = two_arm_candidates(
                self.scene.model, self.robots, self.grip_sites, self.states, self.twin_states,
                substep_before=substep_before, held=self.held, twin_model=self.scene.twin_model)
        return self._by_timing[substep_before]


def _derive(key: str, x: np.ndarray, cands: _Candidates, env_name: str) -> tuple[ObjectLayout, list]:
    """The layout of ``key`` and the candidates it was matched with: the states' own
    quantities, else the quantities one physics step before them (:func:`scene_candidates`),
    else (``obs/object``) the same around the shipped table's scalars (:func:`_table_flags`)."""
    shipped = shipped_layout(env_name) if key == OBJECT_KEY else None
    reference = shipped if shipped is not None and shipped.width == x.shape[1] else None
    try:
        return _derive_timed(key, x, cands, env_name, reference)
    except MirrorgenError as exact:
        flags = _table_flags(x, reference)
        if not flags:
            raise
        flag_cols = {c for f in flags for c in range(f.start, f.stop)}
        keep = [c for c in range(x.shape[1]) if c not in flag_cols]
        try:  # the reference's columns are the key's: it breaks ties only through the mapping below
            layout, matched = _derive_timed(key, x[:, keep], cands, env_name, _without(reference, keep))
        except MirrorgenError:
            raise exact from None
        comps = []
        for c in layout.components:  # back to the key's own columns
            start, stop = keep[c.start], keep[c.stop - 1] + 1
            if stop - start != c.stop - c.start:
                raise exact from None
            comps.append(dataclasses.replace(c, start=start, stop=stop))
        spans = ", ".join(f"[{f.start}:{f.stop}] {f.name}" for f in flags)
        flags01 = all(np.isin(x[:, f.slice], (0.0, 1.0)).all() for f in flags)
        what = "0/1 flags" if flags01 else "mirror-invariant scalars"
        return dataclasses.replace(layout, components=tuple(sorted(comps + flags, key=lambda c: c.start)),
                                   source=f"{layout.source}; {what} of the task's code from the shipped table: "
                                          f"{spans}"), matched


def _derive_timed(key: str, x: np.ndarray, cands: _Candidates, env_name: str,
                  reference: ObjectLayout | None = None) -> tuple[ObjectLayout, list]:
    """:func:`derive_layout` for the observations' timing: at their states
    (``dataset_states_to_obs``), one physics step before them (:data:`SUBSTEP_NOTE`), else at
    some physics step of the control step before them (:data:`LAG_NOTE`). The error is the
    exact timing's."""
    try:
        return derive_layout(key, x, cands(), env_name, reference), cands()
    except MirrorgenError as exact:
        for note, timed in ((SUBSTEP_NOTE, lambda: cands(substep_before=True)),
                            (LAG_NOTE, lambda: lagged(cands(), cands(substep_before=True), cands.substeps))):
            try:
                layout = derive_layout(key, x, timed(), env_name, reference)
            except MirrorgenError:
                continue
            return dataclasses.replace(layout, source=f"{layout.source}; {note}"), timed()
        raise exact from None


def _table_flags(x: np.ndarray, reference: ObjectLayout | None) -> list:
    """The shipped table's mirror-invariant scalars of ``obs/object``: 0/1 flags in the data
    (ToolHang's ``frame_is_assembled``, ``tool_on_frame``) and quantities the task's own code
    computes from several frames (TwoArmPegInHole's ``angle``, ``t``, ``d``: the peg's axis against
    the hole), which no single candidate gives and whose invariance only the table (read from the
    task's source and checked against the sim by ``scripts/gen_object_layouts.py``) knows. Empty
    without a table of the key's width; the other columns must still match the table's components
    (:func:`_check_table`)."""
    if reference is None:
        return []
    return [c for c in reference.components if c.kind == "scalar_unchanged" and c.body is None
            and np.isfinite(x[:, c.start:c.stop]).all()]


def _without(reference: ObjectLayout | None, keep: list[int]) -> ObjectLayout | None:
    """``reference`` on the columns ``keep`` only (components wholly inside them, renumbered)."""
    if reference is None:
        return None
    index = {c: i for i, c in enumerate(keep)}
    comps = [dataclasses.replace(c, start=index[c.start], stop=index[c.stop - 1] + 1) for c in reference.components
             if all(k in index for k in range(c.start, c.stop))]
    return dataclasses.replace(reference, components=tuple(comps))


def _check_twin(key: str, layout: ObjectLayout, mirrored: np.ndarray, cands) -> None:
    """Each derived component's rule against its quantity recomputed in the twin."""
    by_label = {c.label: c for c in cands}
    for comp in layout.components:
        c = by_label.get(comp.derived_from)
        if c is None:
            continue
        got, want = mirrored[:, comp.slice], c.twin
        err = np.abs(got - want)
        if c.signless:
            err = np.minimum(err, np.abs(got + want))
        err = err.max(axis=1, initial=0.0)
        if c.twin_slack is not None:
            err = np.maximum(err - c.twin_slack, 0.0)
        worst = float(np.nanmax(err, initial=0.0))
        if worst > TWIN_TOL:
            raise MirrorgenError(f"slice [{comp.start}:{comp.stop}] is {c.label}, but its {comp.kind} rule gives "
                                 f"the twin a value {worst:.2g} away from the same quantity in the twin's states",
                                 key=key, hint=f"pass --object-layout FILE.json, --rule {key}=ROLE or --drop {key}")


def _timed_as(shipped: ObjectLayout, derived: ObjectLayout) -> ObjectLayout:
    """``shipped`` read at the derived layout's observation timing: both mirror the same rows,
    and the signs of half turns depend on it (:func:`mirrorgen.mirror.rules.mirror_with_layout`)."""
    notes = [n for n in (SUBSTEP_NOTE, LAG_NOTE) if n in derived.source and n not in shipped.source]
    return dataclasses.replace(shipped, source="; ".join([shipped.source, *notes])) if notes else shipped


def _check_table(key: str, derived: ObjectLayout, shipped: ObjectLayout, mine: np.ndarray, theirs: np.ndarray) -> None:
    """Derived and shipped layouts must mirror the same rows identically, slice by slice."""
    if shipped.width != derived.width:
        raise MirrorgenError(f"the derived layout has {derived.width} columns, the shipped table's "
                             f"{shipped.env_name} layout {shipped.width}", key=key,
                             hint="pass --object-layout FILE.json to choose one")
    for comp in shipped.components:
        err = float(np.abs(mine[:, comp.slice] - theirs[:, comp.slice]).max(initial=0.0))
        if err > TWIN_TOL:
            der = [c for c in derived.components if c.start < comp.stop and c.stop > comp.start]
            raise MirrorgenError(
                f"slice [{comp.start}:{comp.stop}]: the shipped table's {comp.name} ({comp.kind}) and the derived "
                f"{', '.join(f'{c.derived_from} ({c.kind})' for c in der)} mirror differently (by {err:.2g})",
                key=key, hint="pass --object-layout FILE.json to choose one")


def resolve_layouts(builder, f: h5py.File, context) -> dict[str, ObjectLayout]:
    """Every needed layout, by ``obs/`` key (see the module docstring). ``context(grp, name, xml,
    read)`` is the builder's per-demo context factory."""
    from mirrorgen.io import dataset
    from mirrorgen.mirror.builder import DemoReader
    from mirrorgen.mirror.rules import mirror_with_layout

    keys = keys_to_derive(builder.roles)
    env_name = builder.env_args.get("env_name", "")
    layouts: dict[str, ObjectLayout] = {}
    if OBJECT_KEY in keys and builder.options.object_layout:
        layouts[OBJECT_KEY] = load_object_layout(env_name, path=builder.options.object_layout)
        keys.remove(OBJECT_KEY)
    if not keys:
        return layouts
    name = builder.names[0]
    grp = f["data"][name]
    if "states" not in grp:
        return _without_states(keys, layouts, env_name, builder.file, name)
    read = DemoReader(grp, builder.file, name, int(grp["actions"].shape[0]))
    xml = dataset.model_xml(grp, file=builder.file, demo=name)
    ctx = context(grp, name, xml, read)
    cands = _Candidates(ctx.frames, ctx, builder.env_args)
    for key in keys:
        if key not in grp:
            continue
        x = read(key).astype(np.float64)
        try:
            layout, matched = _derive(key, x, cands, env_name)
            _check_twin(key, layout, mirror_with_layout(x, ctx, key, layout), matched)
            shipped = shipped_layout(env_name) if key == OBJECT_KEY else None
            if shipped is not None:
                _check_table(key, layout, shipped, mirror_with_layout(x, ctx, key, layout),
                             mirror_with_layout(x, ctx, key, _timed_as(shipped, layout)))
                layout = dataclasses.replace(layout, source=f"{layout.source}; agrees with {shipped.source}")
        except MirrorgenError as exc:
            raise exc.at(file=builder.file, demo=name, key=key) from None
        layouts[key] = layout
    return layouts


def _without_states(keys: list[str], layouts: dict[str, Any], env_name: str, file: str, demo: str):
    for key in keys:
        if key != OBJECT_KEY:
            raise MirrorgenError("no mirror rule for this key, and the demo has no states to identify it from",
                                 file=file, demo=demo, key=key,
                                 hint=f"give it one with --rule {key}=ROLE or leave it out with --drop {key}")
        try:
            layouts[key] = load_object_layout(env_name)
        except MirrorgenError as exc:
            raise exc.at(file=file, key=key) from None
    return layouts


def resolve_two_arm_layout(builder, f: h5py.File, scene_for) -> dict[str, ObjectLayout]:
    """A two-arm file's ``obs/object`` layout, derived from its first demo as single-arm layouts are
    (:func:`two_arm_candidates`; the shipped table's 0/1 flags and ties, and the table as the check),
    each component's rule checked against the twin's own quantity (a displacement from robot i's grip
    site against the twin's robot i: :func:`mirrorgen.mirror.two_arm.mirror_two_arm_object`).
    ``scene_for(xml, demo)``: the builder's :class:`~mirrorgen.scene.two_arm.TwoArmScene` of a scene."""
    from mirrorgen.io import dataset
    from mirrorgen.mirror.builder import DemoReader
    from mirrorgen.mirror.two_arm import mirror_two_arm_object, object_normals

    if builder.roles.get(OBJECT_KEY, "drop") == "drop":
        return {}
    name = builder.names[0]
    grp = f["data"][name]
    if "states" not in grp:
        raise MirrorgenError("two-arm demos need their states (obs/object is identified from them)",
                             file=builder.file, demo=name, key="states")
    read = DemoReader(grp, builder.file, name, int(grp["actions"].shape[0]))
    scene, _ = scene_for(dataset.model_xml(grp, file=builder.file, demo=name), name)
    env_name = builder.env_args.get("env_name", "")
    x = read(OBJECT_KEY).astype(np.float64)
    try:
        cands = _TwoArmCandidates(scene, read("states"), builder.env_args)
        layout, matched = _derive(OBJECT_KEY, x, cands, env_name)
        eef = {f"robot{i}_eef_pos": read(f"obs/robot{i}_eef_pos") for i in (0, 1) if f"obs/robot{i}_eef_pos" in grp}
        normals = object_normals(scene, cands.states)

        def mirrored(lay: ObjectLayout) -> np.ndarray:
            return mirror_two_arm_object(x, eef, lay, scene, normals, cands.twin_states)
        _check_twin(OBJECT_KEY, layout, mirrored(layout), matched)
        shipped = shipped_layout(env_name)
        if shipped is not None:
            _check_table(OBJECT_KEY, layout, shipped, mirrored(layout), mirrored(shipped))
            layout = dataclasses.replace(layout, source=f"{layout.source}; agrees with {shipped.source}")
    except MirrorgenError as exc:
        raise exc.at(file=builder.file, demo=name, key=OBJECT_KEY) from None
    return {OBJECT_KEY: layout}
