"""`mirrorgen merge`: originals and their mirrored twins in one robomimic file.

robomimic trains on one HDF5 file, so ``merge`` writes SOURCE and its TWIN (made by
``mirrorgen mirror``) into one::

    data/                  attrs: total (recomputed), env_args (SOURCE's), SOURCE's other attrs,
                           mirrorgen (JSON provenance of the merge), and where TWIN's env_args
                           differ (mirrored reset placements) mirrorgen_twin_env_args (TWIN's)
        demo_0 .. demo_{n-1}     SOURCE's demos in source order (sorted by integer index)
        demo_n .. demo_{2n-1}    their twins, same order
                           each with attrs mirrorgen_origin ("original" / "mirrored") and
                           mirrorgen_source_demo (the demo's name in SOURCE, e.g. "demo_3")
    mask/<key>             each SOURCE mask, now listing its demos *and* their twins
    mask/original          the originals;  mask/mirrored  the twins
    mask/<name>            optional: the first N originals and the first K twins

A twin made with ``--recentre`` has keys SOURCE lacks (``*_recentred*``). Every demo of a
robomimic file needs the same keys, so the originals get them too: in the re-centred frame
the mirror is the sign flip ``RHO`` (its own inverse), so an original's re-centred vectors are
``RHO`` times its twin's, with the twin's dtype and compression (equal to computing them from
the original's poses to 1e-15).

Before writing, TWIN is checked to be the twin of SOURCE: its ``data.attrs["mirrorgen"]``
``source_digest`` equals SOURCE's BLAKE2b digest (skippable), it has the same demos with the
same lengths, the same keys (shape, dtype) in every demo, and the same ``env_args`` but for
the constructor arguments that place bodies on every reset, which a twin's ``env_args`` hold at
the bodies' reflections (PickPlace's ``bin1_pos``/``bin2_pos``,
:mod:`mirrorgen.scene.reset_placements`) and its provenance records as mirrored. A robomimic file
has one ``env_args``: the merged file keeps SOURCE's, so a tool that builds the environment from
them resets the twins' demos among the originals' bins; TWIN's are kept beside them
(``mirrorgen_twin_env_args``) and the provenance's ``env_args`` says which arguments differ.

Demo groups are copied with HDF5's object copy (``h5py.Group.copy``): every dataset keeps
its dtype, chunks, compression and attributes, bytes are copied without decoding, and only
one demo is in flight at a time. The output is written beside the target and renamed into
place (:mod:`mirrorgen.io.atomic`); the inputs are only ever opened read-only.
"""
from __future__ import annotations

import contextlib
import json
import logging
import re
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mirrorgen import __version__
from mirrorgen.errors import MirrorgenError, UsageError
from mirrorgen.geometry.recentre import RHO
from mirrorgen.io import dataset
from mirrorgen.io.atomic import atomic_output, refuse_input_as_output
from mirrorgen.io.dataset import is_recentred_key
from mirrorgen.io.content_digest import source_matches
from mirrorgen.io.hdf5 import copy_attrs, creation_kwargs, datasets, decode, json_attr
from mirrorgen.io.episode_stores import episode_arrays, open_episode_stores
from mirrorgen.progress import progress_bar
from mirrorgen.scene.reset_placements import placements_for

log = logging.getLogger("mirrorgen")

ORIGIN_ATTR = "mirrorgen_origin"
SOURCE_DEMO_ATTR = "mirrorgen_source_demo"
ORIGINAL, MIRRORED = "original", "mirrored"
#: where a merged file keeps TWIN's env_args when they differ from SOURCE's (mirrored reset placements)
TWIN_ENV_ARGS_ATTR = "mirrorgen_twin_env_args"
#: masks every merged file gets
HALF_MASKS = (ORIGINAL, MIRRORED)
_MASK_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


@dataclass(frozen=True)
class FilterKey:
    """``--filter-key NAME=N,K``: mask NAME lists the first N originals and the first K twins."""

    name: str
    originals: int
    mirrored: int

    def as_json(self) -> dict[str, int]:
        return {"originals": self.originals, "mirrored": self.mirrored}


def parse_filter_key(text: str) -> FilterKey:
    """``"NAME=N,K"`` -> :class:`FilterKey` (a :class:`UsageError` if malformed)."""
    name, eq, counts = str(text).partition("=")
    name = name.strip()
    parts = counts.split(",")
    try:
        n, k = (int(p) for p in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        n = k = None
    if not eq or n is None or k is None:
        raise UsageError(f"--filter-key must look like NAME=N,K (e.g. few=10,5), got {text!r}")
    _check_mask_name(name, f"--filter-key {text!r}")
    if n < 0 or k < 0 or n + k == 0:
        raise UsageError(f"--filter-key {text!r}: N and K must be >= 0 and not both 0")
    return FilterKey(name, n, k)


def _check_mask_name(name: str, what: str) -> None:
    if not _MASK_NAME_RE.match(name):
        raise UsageError(f"{what}: invalid filter key name {name!r}",
                         hint="use letters, digits, '_', '-' and '.', not starting with '.' or '-'")


@dataclass
class MergeOptions:
    """What the user chose (CLI flags)."""

    overwrite: bool = False
    check_digest: bool = True
    filter_keys: tuple[FilterKey, ...] = field(default_factory=tuple)


# ---------------------------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------------------------

def _first_difference(a: Any, b: Any, path: str = "") -> str | None:
    """Dotted path of the first place two JSON values differ (``None`` if equal)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            sub = f"{path}.{k}" if path else str(k)
            if k not in a or k not in b:
                return sub
            diff = _first_difference(a[k], b[k], sub)
            if diff is not None:
                return diff
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            diff = _first_difference(x, y, f"{path}[{i}]")
            if diff is not None:
                return diff
        return None
    return None if a == b else (path or "(whole value)")


def _demo_layout(grp: h5py.Group, skip_recentred: bool = False) -> dict[str, tuple[tuple[int, ...], str]]:
    """Every dataset of a demo group: path -> (shape, dtype), metadata only."""
    return {path: (tuple(ds.shape), ds.dtype.str) for path, ds in datasets(grp)
            if not (skip_recentred and is_recentred_key(path))}


def _recentred_original(twin_ds: h5py.Dataset) -> np.ndarray:
    """An original's re-centred vectors from its twin's: ``RHO`` on the 9 pose entries."""
    x = twin_ds[()]
    out = x.copy()
    out[:, :9] = x[:, :9] * RHO.astype(x.dtype)
    return out


def _check_data_entries(f: h5py.File, file: str) -> list[str]:
    """The demo names, checking that data/ holds demos and nothing else."""
    names = dataset.require_demos(f, file)
    extra = [k for k in f["data"].keys() if k not in set(names)]
    if extra:
        raise MirrorgenError(f"unexpected entries under data/: {extra[:5]}", file=file, key=f"data/{extra[0]}",
                             hint="merge expects robomimic files with only demo_<i> groups under data/")
    return names


def verify_twin(fs: h5py.File, ft: h5py.File, source: Path, twin: Path, *,
                check_digest: bool = True) -> dict[str, Any]:
    """Check that ``ft`` is the mirrored twin of ``fs``; return the twin's provenance.

    Raises a one-line :class:`MirrorgenError` naming the first mismatch.
    """
    s_file, t_file = str(source), str(twin)
    names = _check_data_entries(fs, s_file)
    prov = json_attr(ft["data"].attrs.get("mirrorgen"))
    if isinstance(prov, dict) and prov.get("kind") == "merge":
        raise MirrorgenError("is a merged file (mirrorgen merge output), not a twin", file=t_file, key="mirrorgen",
                             hint="pass the output of mirrorgen mirror as TWIN")
    if not isinstance(prov, dict) or not isinstance(prov.get("source_digest"), str):
        has_own = isinstance(json_attr(fs["data"].attrs.get("mirrorgen")), dict)
        hint = ("SOURCE has one: are SOURCE and TWIN swapped?" if has_own
                else f"make the twin with: mirrorgen mirror {source.name} TWIN.hdf5")
        raise MirrorgenError("is not a mirrorgen twin: no data.attrs['mirrorgen'] with a source_digest",
                             file=t_file, key="mirrorgen", hint=hint)
    result = {"provenance": prov, "source_digest": None, "recentred": bool(prov.get("recentre"))}
    if check_digest:
        same, digest = source_matches(source, prov["source_digest"])
        result["source_digest"] = digest
        if not same:
            made_from = prov.get("source_file") or "another file"
            raise MirrorgenError(
                f"is not a twin of {source.name}: it was mirrored from {made_from!r} "
                f"({_short_digest(prov['source_digest'])}), {source.name} is {_short_digest(digest)}",
                file=t_file, key="mirrorgen.source_digest",
                hint="if SOURCE is a rewritten copy (e.g. h5repack) of the twin's source, pass --no-check")
    t_names = _check_data_entries(ft, t_file)
    if t_names != names:
        only_s = [n for n in names if n not in set(t_names)]
        only_t = [n for n in t_names if n not in set(names)]
        what = (f"{only_s[0]} is in {source.name} but not in the twin" if only_s
                else f"{only_t[0]} is in the twin but not in {source.name}")
        raise MirrorgenError(f"demos differ from {source.name}'s ({len(t_names)} vs {len(names)} demos): {what}",
                             file=t_file, demo=(only_s or only_t)[0])
    for name in names:
        n_s = dataset.num_samples(fs, name, s_file)
        n_t = dataset.num_samples(ft, name, t_file)
        if n_s != n_t:
            raise MirrorgenError(f"has {n_t} samples but {source.name} has {n_s}", file=t_file, demo=name,
                                 key="num_samples")
        a = _demo_layout(fs["data"][name])
        b = _demo_layout(ft["data"][name], skip_recentred=result["recentred"])
        if a != b:
            key = next((k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)))
            what = ("missing in the twin" if key not in b else f"not in {source.name}" if key not in a
                    else f"shape/dtype {b[key][0]} {b[key][1]} vs {a[key][0]} {a[key][1]} in {source.name}")
            raise MirrorgenError(f"keys differ from {source.name}'s: {what}", file=t_file, demo=name, key=key,
                                 hint="every demo of a robomimic file needs the same keys; mirror without "
                                      "--drop to merge")
    result["env_args"] = _env_args_difference(dataset.env_args(fs, s_file), dataset.env_args(ft, t_file), prov,
                                              source, t_file)
    return result


def _env_kwargs(env_args: dict[str, Any]) -> dict[str, Any]:
    kwargs = env_args.get("env_kwargs")
    return kwargs if isinstance(kwargs, dict) else {}


def _env_args_difference(e_s: dict[str, Any], e_t: dict[str, Any], prov: dict[str, Any], source: Path,
                         t_file: str) -> dict[str, Any]:
    """The env kwargs in which TWIN's env_args differ from SOURCE's, each a reset placement the
    twin's provenance records as mirrored (kwarg -> body, SOURCE's value, TWIN's); any other
    difference is one error line."""
    bodies = {p.kwarg: p.body for p in placements_for(str(e_s.get("env_name", "")))}
    record = prov.get("env_args") if isinstance(prov.get("env_args"), dict) else {}
    mirrored = record.get("env_kwargs_mirrored") if isinstance(record.get("env_kwargs_mirrored"), dict) else {}

    def rest(e: dict[str, Any]) -> dict[str, Any]:
        return {**e, "env_kwargs": {k: v for k, v in _env_kwargs(e).items() if k not in bodies}}
    where, why, differ = _first_difference(rest(e_s), rest(e_t)), "", {}
    s_kw, t_kw = _env_kwargs(e_s), _env_kwargs(e_t)
    for kwarg in ([] if where is not None else bodies):
        if s_kw.get(kwarg) == t_kw.get(kwarg):
            continue
        rec = mirrored.get(kwarg)
        if not isinstance(rec, dict) or rec.get("to") != t_kw.get(kwarg):
            where, why = f"env_kwargs.{kwarg}", ", which the twin's provenance does not record as mirrored"
            break
        differ[kwarg] = {"body": bodies[kwarg], "source": s_kw.get(kwarg, rec.get("from")), "twin": t_kw[kwarg]}
    if where is not None:
        raise MirrorgenError(f"env_args differ from {source.name}'s at {where}{why}", file=t_file, key="env_args",
                             hint="both halves must come from the same environment")
    return differ


def _short_digest(d: str) -> str:
    return d[: len("blake2b:") + 12] + "..." if len(d) > len("blake2b:") + 12 else d


def _read_masks(f: h5py.File, names: list[str], file: str) -> dict[str, list[str]]:
    """``mask/<key>`` -> demo names (decoded), checked to name existing demos."""
    if "mask" not in f:
        return {}
    known = set(names)
    out: dict[str, list[str]] = {}
    for key, obj in f["mask"].items():
        if not isinstance(obj, h5py.Dataset):
            raise MirrorgenError("is not a dataset of demo names", file=file, key=f"mask/{key}")
        values = [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in np.asarray(obj[()]).reshape(-1)]
        unknown = [v for v in values if v not in known]
        if unknown:
            raise MirrorgenError(f"names {unknown[0]!r}, which is not a demo under data/", file=file,
                                 key=f"mask/{key}")
        out[key] = values
    return out


def _write_mask(mask: h5py.Group, key: str, names: list[str], attrs_from: h5py.Dataset | None = None) -> None:
    """Bytes array (dtype ``S``) sorted by demo index, as robomimic writes and reads masks."""
    names = sorted(set(names), key=lambda n: int(n[len("demo_"):]))
    width = max([len(n) for n in names] + [1])
    ds = mask.create_dataset(key, data=np.array([n.encode("ascii") for n in names], dtype=f"S{width}"))
    if attrs_from is not None:
        copy_attrs(attrs_from, ds)


# ---------------------------------------------------------------------------------------------
# the merge
# ---------------------------------------------------------------------------------------------

def _check_filter_keys_unique(options: MergeOptions) -> None:
    seen: set[str] = set()
    for fk in options.filter_keys:
        if fk.name in seen:
            raise UsageError(f"--filter-key {fk.name!r} given twice")
        seen.add(fk.name)


def _check_filter_keys(options: MergeOptions, s_masks: dict[str, list[str]], n: int) -> None:
    """``--filter-key`` names are new and their counts fit the file."""
    for fk in options.filter_keys:
        if fk.name in s_masks or fk.name in HALF_MASKS:
            raise UsageError(f"--filter-key {fk.name!r}: a mask of that name already exists "
                             f"({', '.join(sorted([*s_masks, *HALF_MASKS]))})")
        if fk.originals > n or fk.mirrored > n:
            raise UsageError(f"--filter-key {fk.name}={fk.originals},{fk.mirrored}: the file has only {n} "
                             f"originals and {n} twins")


def _source_masks(fs: h5py.File, ft: h5py.File, names: list[str], source: Path, twin: Path) -> dict[str, list[str]]:
    """SOURCE's masks (used for both halves), refusing names merge writes itself."""
    s_masks = _read_masks(fs, names, str(source))
    if _read_masks(ft, names, str(twin)) != s_masks:
        log.warning("warning: %s's masks differ from %s's; %s's masks are used for both halves",
                    twin.name, source.name, source.name)
    for key in HALF_MASKS:
        if key in s_masks:
            raise MirrorgenError(f"already has a mask named {key!r}, which merge writes itself", file=str(source),
                                 key=f"mask/{key}", hint="rename or delete that mask (is SOURCE already merged?)")
    return s_masks


@dataclass
class _Plan:
    """The merge decided before writing: names in and out, masks, what was checked."""

    names: list[str]
    s_masks: dict[str, list[str]]
    checked: dict[str, Any]

    def __post_init__(self):
        self.index = {old: i for i, old in enumerate(self.names)}

    @property
    def n(self) -> int:
        return len(self.names)

    def original_name(self, old: str) -> str:
        return f"demo_{self.index[old]}"

    def mirrored_name(self, old: str) -> str:
        return f"demo_{self.n + self.index[old]}"


def _provenance(plan: _Plan, fs: h5py.File, source: Path, twin: Path, options: MergeOptions) -> dict[str, Any]:
    n = plan.n
    return {
        "kind": "merge",
        "mirrorgen_version": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        # nested, not top-level like a twin's, so a merged file never passes for a twin
        "inputs": {"source": {"file": source.name, "digest": plan.checked["source_digest"],
                              "digest_checked": options.check_digest},
                   "twin": {"file": twin.name}},
        "layout": {"original": ["demo_0", f"demo_{n - 1}"], "mirrored": [f"demo_{n}", f"demo_{2 * n - 1}"],
                   "order": "source order (integer demo index); twins in the same order"},
        "masks": sorted([*plan.s_masks, *HALF_MASKS, *(fk.name for fk in options.filter_keys)]),
        "filter_keys": {fk.name: fk.as_json() for fk in options.filter_keys},
        "env_args": _env_args_provenance(plan.checked["env_args"]),
        "twin_mirrorgen": plan.checked["provenance"],
        "source_mirrorgen": json_attr(fs["data"].attrs.get("mirrorgen")),
    }


def _env_args_provenance(differ: dict[str, Any]) -> dict[str, Any]:
    """What the merged file's provenance says about its env_args (SOURCE's)."""
    out: dict[str, Any] = {"kept": "source", "differ_in": differ}
    if differ:
        out["twin_env_args"] = f"data.attrs['{TWIN_ENV_ARGS_ATTR}']"
        out["note"] = ("a robomimic file has one env_args: these are the originals', so tools that build the "
                       "environment from them (robomimic's playback, MimicGen) reset the twins' demos among the "
                       "originals' " + ", ".join(d["body"] for d in differ.values()))
    return out


def _copy_demo(data: h5py.Group, f: h5py.File, ft: h5py.File, old: str, new: str, origin: str,
               recentred: bool) -> h5py.Group:
    """``f``'s demo ``old`` as ``data/<new>``, with its origin attrs (and, for an original of a
    ``--recentre`` twin, the re-centred keys from its twin's)."""
    f.copy(f["data"][old], data, name=new)
    grp = data[new]
    if origin == ORIGINAL and recentred:
        for path, ds in datasets(ft["data"][old]):
            if is_recentred_key(path):
                grp.create_dataset(path, data=_recentred_original(ds), **creation_kwargs(ds))
    grp.attrs[ORIGIN_ATTR] = origin
    grp.attrs[SOURCE_DEMO_ATTR] = old
    if "num_samples" not in grp.attrs:
        grp.attrs["num_samples"] = int(grp["actions"].shape[0])
    return grp


def _write_masks(out: h5py.File, fs: h5py.File, plan: _Plan, options: MergeOptions) -> dict[str, int]:
    """Every mask of the merged file; its size by name."""
    names = plan.names
    originals = [plan.original_name(m) for m in names]
    twins = [plan.mirrored_name(m) for m in names]
    mask = out.create_group("mask", track_order=True)
    for key, members in plan.s_masks.items():
        both = [plan.original_name(m) for m in members] + [plan.mirrored_name(m) for m in members]
        _write_mask(mask, key, both, attrs_from=fs["mask"][key])
    _write_mask(mask, ORIGINAL, originals)
    _write_mask(mask, MIRRORED, twins)
    for fk in options.filter_keys:
        _write_mask(mask, fk.name, originals[: fk.originals] + twins[: fk.mirrored])
    return {key: int(mask[key].shape[0]) for key in mask}


def _open_outputs(stack: contextlib.ExitStack, fs: h5py.File, paths: tuple, options: MergeOptions,
                  image_codec: str, provenance: dict[str, Any], lerobot_settings):
    """The merged HDF5 file (open on its temporary), the zarr store and the LeRobot dataset
    (None where not asked for). ``paths``: (source, twin, output, zarr, lerobot)."""
    source, twin, output, zarr_target, lerobot_path = paths
    tmp = stack.enter_context(atomic_output(output, overwrite=options.overwrite))
    # entered after the HDF5 temporary: they are finalised first, and if that fails the HDF5
    # output is discarded too
    store, lerobot = open_episode_stores(stack, fs, zarr_path=zarr_target, image_codec=image_codec,
                                         lerobot_path=lerobot_path, lerobot_settings=lerobot_settings,
                                         overwrite=options.overwrite, provenance=provenance,
                                         inputs=(source, twin, output, zarr_target))
    return stack.enter_context(h5py.File(tmp, "w", track_order=True)), store, lerobot


def merge_files(source: str | Path, twin: str | Path, output: str | Path, options: MergeOptions | None = None, *,
                zarr_path: str | Path | None = None, image_codec: str = "blosc",
                progress: bool = True, lerobot_path: str | Path | None = None,
                lerobot_settings=None) -> dict[str, Any]:
    """Write SOURCE's demos and then TWIN's into ``output`` (atomically). Returns a summary.

    With ``lerobot_path``, also write a LeRobot dataset from the merged file, each original
    followed by its twin (:mod:`mirrorgen.io.lerobot.store`).

    With ``zarr_path``, also write the merged store from the merged file: every merged demo as
    one episode (``meta/episode_mirrored`` from its origin, ``meta/episode_source`` = the
    demo's name in SOURCE), in the merged file's order.
    """
    options = options or MergeOptions()
    source, twin, output = Path(source), Path(twin), Path(output)
    zarr_target = Path(zarr_path) if zarr_path is not None else None
    refuse_input_as_output([output, zarr_target], [source, twin])
    _check_filter_keys_unique(options)
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        fs = stack.enter_context(dataset.open_dataset(source))
        ft = stack.enter_context(dataset.open_dataset(twin))
        checked = verify_twin(fs, ft, source, twin, check_digest=options.check_digest)
        names = dataset.demo_names(fs)
        plan = _Plan(names, _source_masks(fs, ft, names, source, twin), checked)
        _check_filter_keys(options, plan.s_masks, plan.n)
        provenance = _provenance(plan, fs, source, twin, options)
        out, store, lerobot = _open_outputs(stack, fs, (source, twin, output, zarr_target, lerobot_path), options,
                                            image_codec, provenance, lerobot_settings)
        copy_attrs(fs, out)
        data = out.create_group("data", track_order=True)
        total = 0
        jobs = [(fs, old, plan.original_name(old), ORIGINAL) for old in names]
        jobs += [(ft, old, plan.mirrored_name(old), MIRRORED) for old in names]
        for f, old, new, origin in progress_bar(jobs, desc="merge", enabled=progress):
            grp = _copy_demo(data, f, ft, old, new, origin, checked["recentred"])
            total += int(grp.attrs["num_samples"])
            if store is not None:
                lazy = {path: ds for path, ds in datasets(grp)}
                store.add_episode({k: v[()] for k, v in episode_arrays(lazy).items()},
                                  mirrored=origin == MIRRORED, source=old)
        if lerobot is not None:
            for old in progress_bar(names, desc="lerobot", enabled=progress):
                lerobot.add_demo(data[plan.original_name(old)], mirrored=False, source=old)
                lerobot.add_demo(data[plan.mirrored_name(old)], mirrored=True, source=old)
        mask_sizes = _write_masks(out, fs, plan, options)
        copy_attrs(fs["data"], data, skip=("mirrorgen", "total"))
        data.attrs["total"] = total
        if checked["env_args"]:
            data.attrs[TWIN_ENV_ARGS_ATTR] = decode(ft["data"].attrs["env_args"])
        data.attrs["mirrorgen"] = json.dumps(provenance)
    n = plan.n
    return {"source": str(source), "twin": str(twin), "output": str(output), "originals": n, "mirrored": n,
            "demos": 2 * n, "steps": total, "masks": mask_sizes, "source_digest_checked": options.check_digest,
            "seconds": round(time.perf_counter() - t0, 3), "zarr": str(zarr_target) if zarr_target else None,
            "lerobot": str(lerobot_path) if lerobot_path else None}
