"""`mirrorgen mirror`: write the mirrored twin of a robomimic / MimicGen HDF5 file.

The twin has the input's schema exactly: the same groups, datasets (dtype, shape, chunks,
compression), attributes and demo names; only values change, each by its key's role
(:mod:`mirrorgen.mirror.roles`). Demos stream one at a time (memory bounded by the largest
demo); the output is written beside the target and renamed into place
(:mod:`mirrorgen.io.atomic`). ``--zarr`` adds the merged store, ``--lerobot`` a LeRobot
dataset of originals and twins, ``--centred-source`` the source with ``--centre``'d images.

The twin's ``env_args`` are the source's, except the constructor arguments that place bodies on
every reset (PickPlace's ``bin1_pos``/``bin2_pos``, :mod:`mirrorgen.scene.reset_placements`): they
are set to the bodies' places in the twin's ``model_file``, so that an environment built from
the twin's ``env_args`` resets into the twin's scene; the provenance's ``env_args`` says which.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import time
from pathlib import Path
from typing import Any

import h5py

from mirrorgen.errors import MirrorgenError
from mirrorgen.io import dataset
from mirrorgen.io.atomic import atomic_output, refuse_input_as_output, scratch_directory
from mirrorgen.io.content_digest import combine, header_digest, resolved
from mirrorgen.io.hdf5 import copy_attrs, copy_image_groups, decode, set_attrs, write_demo
from mirrorgen.io.write_behind import WriteBehind
from mirrorgen.io.episode_stores import episode_arrays, open_episode_stores
from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder
from mirrorgen.mirror.workers import Packing, centred_attrs, choose_workers, mirrored_demos
from mirrorgen.progress import progress_bar
from mirrorgen.scene import reset_placements

__all__ = ["MirrorOptions", "mirror_file"]

log = logging.getLogger("mirrorgen")


def _open_hdf5_output(stack: contextlib.ExitStack, path, f: h5py.File, options: MirrorOptions,
                      need_bytes: int) -> tuple[h5py.Group, WriteBehind]:
    """A new HDF5 output beside ``path`` (renamed into place when ``stack`` closes) with the
    input's root attributes; its ``data`` group, and the thread that writes its contiguous
    datasets (every write finished before the file closes)."""
    tmp = stack.enter_context(atomic_output(path, overwrite=options.overwrite, need_bytes=need_bytes))
    out = stack.enter_context(h5py.File(tmp, "w", track_order=True))
    behind = stack.enter_context(WriteBehind(out))
    copy_attrs(f, out)
    return out.create_group("data", track_order=True), behind


def _finish(f: h5py.File, data: h5py.Group, provenance: dict[str, Any], env_args: str | None = None) -> None:
    """The input's masks and ``data`` attributes (``env_args`` replaced by the given JSON text,
    in its place), and the provenance, in an output."""
    if "mask" in f:
        f.copy(f["mask"], data.file, name="mask")
    attrs = {k: v for k, v in f["data"].attrs.items() if k != "mirrorgen"}
    if env_args is not None:
        attrs["env_args"] = env_args
    set_attrs(data, attrs)
    data.attrs["mirrorgen"] = json.dumps(provenance)


class _ResetPlacements:
    """The twin's values of the constructor arguments that place bodies on every reset
    (:mod:`mirrorgen.scene.reset_placements`): read from the first twin demo's ``model_file``,
    every other demo's checked to agree (``env_args`` hold one value per file)."""

    def __init__(self, env_args: dict[str, Any], file: str):
        self.env_args, self.file = env_args, file
        self.placements = reset_placements.placements_for(env_args.get("env_name", ""))
        self.first: str | None = None
        self.source: dict[str, list[float]] = {}
        self.twin: dict[str, list[float]] = {}
        self._seen: set[str] = set()  # digests of the twin model_files already checked (demos may share one)

    def add(self, name: str, src_grp, twin_grp: h5py.Group) -> None:
        if not self.placements:
            return
        xml = dataset.model_xml(twin_grp, file=self.file, demo=name)
        key = hashlib.blake2b(xml.encode("utf-8", "replace"), digest_size=16).hexdigest()
        if key in self._seen:
            return
        self._seen.add(key)
        values = reset_placements.placement_values(xml, self.placements, file=self.file, demo=name)
        if self.first is None:
            self.first, self.twin = name, values
            src_xml = dataset.model_xml(src_grp, file=self.file, demo=name)
            self.source = reset_placements.placement_values(src_xml, self.placements, file=self.file, demo=name)
            return
        reset_placements.check_same_placements(self.twin, values, first_demo=self.first, file=self.file, demo=name)

    def provenance(self) -> dict[str, Any]:
        """The provenance's ``env_args``: which env_kwargs were mirrored, from what to what."""
        env = self.env_args.get("env_name", "")
        out: dict[str, Any] = {"env_kwargs_mirrored": {}, "success_check": reset_placements.success_note(env)}
        if self.twin:
            out["env_kwargs_mirrored"] = reset_placements.mirrored_kwargs(self.env_args, self.placements,
                                                                          self.source, self.twin)
            out["reason"] = (f"{env} puts these bodies at these constructor arguments on every reset, "
                             "reset_from_xml_string included: set to the bodies' places in the twin's model_file, "
                             "an env built from the twin's env_args resets into the twin's scene")
        return out

    def env_args_json(self, raw: Any) -> str | None:
        """The twin's ``data.attrs["env_args"]`` (None: the source's, unchanged)."""
        if not self.twin:
            return None
        text = decode(raw)
        indent = 4 if isinstance(text, str) and "\n" in text else None  # as the source was written
        return json.dumps(reset_placements.with_placements(self.env_args, self.twin), indent=indent)


class _Outputs:
    """Where each mirrored demo goes: the twin, and optionally the centred source and the zarr store."""

    def __init__(self, f: h5py.File, data: tuple[h5py.Group, WriteBehind],
                 centred: tuple[h5py.Group, WriteBehind] | None, store, lerobot, packed: bool):
        (self.data, self.behind), (self.centred, self.centred_behind) = data, centred or (None, None)
        self.f, self.store, self.packed = f, store, packed
        self.lerobot = lerobot
        self.digests: list[tuple[str, Any]] = []  # (demo, its content digest or a future of it)
        self.placements: _ResetPlacements | None = None  # set by mirror_file

    @property
    def want_original(self) -> bool:
        """Whether the workers must send back the source demo's arrays too."""
        return self.store is not None or self.centred is not None or self.lerobot is not None

    @property
    def want_arrays(self) -> bool:
        """Whether packed workers must send back the twin's arrays (beside its file image)."""
        return self.store is not None or self.lerobot is not None

    def source_digest(self) -> str:
        """The input's content digest (:mod:`mirrorgen.io.content_digest`) from its demos'."""
        return combine(header_digest(self.f), [(n, resolved(d)) for n, d in self.digests])

    def set_provenance(self, provenance: dict[str, Any]) -> None:
        """The final provenance (with the source digest) in the episode stores too."""
        for store in (self.store, self.lerobot):
            if store is not None:
                store.set_provenance(provenance)

    def add(self, name: str, payload, attrs_or_arrays, original, digest, tree) -> int:
        """Write one demo as the workers delivered it; its number of steps. ``tree``: the source
        demo's walk when this process mirrored it (its group and datasets already open)."""
        src_grp = tree.grp if tree is not None else self.f["data"][name]
        self.digests.append((name, digest))
        if self.packed:
            copy_image_groups(payload, {"twin": self.data, "centred": self.centred}, name)
            arrays = attrs_or_arrays
        else:
            arrays, attrs = payload, attrs_or_arrays
            write_demo(self.data, src_grp, name, arrays, attrs, tree, self.behind)
            if self.centred is not None:
                write_demo(self.centred, src_grp, name, original, centred_attrs(src_grp, attrs), tree,
                           self.centred_behind)
        if self.placements is not None:
            self.placements.add(name, tree if tree is not None else src_grp, self.data[name])
        if self.store is not None:
            self.store.add_episode(episode_arrays(original), mirrored=False, source=name)
            self.store.add_episode(episode_arrays(arrays), mirrored=True, source=name)
        if self.lerobot is not None:
            self.lerobot.add_episode(original, model_file=src_grp.attrs.get("model_file"), mirrored=False, source=name)
            self.lerobot.add_episode(arrays, model_file=self.data[name].attrs.get("model_file"), mirrored=True,
                                     source=name)
        return int((tree.get("actions") if tree is not None else src_grp["actions"]).shape[0])


def _open_outputs(stack, f, src: Path, dst: Path, options: MirrorOptions, provenance, zarr_path,
                  image_codec: str, centred_source, packed: bool, lerobot_path, lerobot_settings) -> _Outputs:
    """Every output of the run, opened in the order they are published (zarr, LeRobot,
    centred, twin)."""
    store, lerobot = open_episode_stores(stack, f, zarr_path=zarr_path, image_codec=image_codec,
                                         lerobot_path=lerobot_path, lerobot_settings=lerobot_settings,
                                         overwrite=options.overwrite, provenance=provenance,
                                         inputs=(src, dst, zarr_path, centred_source))
    size = src.stat().st_size  # the twin has the input's schema and compression: about its size
    centred = None
    if centred_source is not None:
        centred = _open_hdf5_output(stack, centred_source, f, options, size)
    data = _open_hdf5_output(stack, dst, f, options, size)
    return _Outputs(f, data, centred, store, lerobot, packed)


def mirror_file(src: str | Path, dst: str | Path, options: MirrorOptions | None = None, *,
                zarr_path: str | Path | None = None, image_codec: str = "blosc",
                progress: bool = True, workers: int = 1,
                centred_source: str | Path | None = None,
                executor: str = "local", ray_address: str | None = None,
                lerobot_path: str | Path | None = None, lerobot_settings=None) -> dict[str, Any]:
    """Write the mirrored twin of ``src`` to ``dst`` (atomically). Returns a summary.

    With ``lerobot_path``, also write originals and twins as one LeRobot dataset
    (:mod:`mirrorgen.io.lerobot.store`, ``lerobot_settings`` a ``LeRobotSettings``).

    With ``zarr_path``, also write the merged store: for every demo its original and then its
    twin, as consecutive episodes (``meta/episode_mirrored``, ``meta/episode_source``).
    """
    options = options or MirrorOptions()
    src, dst = Path(src), Path(dst)
    if centred_source is not None and not options.centre:
        raise MirrorgenError("--centred-source needs --centre CAMERA", file=str(centred_source))
    refuse_input_as_output([dst, zarr_path, centred_source], [src])
    t0 = time.perf_counter()
    builder = TwinBuilder(src, options)
    steps = 0
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(dataset.open_dataset(src))
        builder.plan(f)
        workers, workers_note = choose_workers(builder, f, workers, executor)
        if workers_note:
            log.info("%s", workers_note)
        # workers (or Ray) also write and compress each demo; the parent copies compressed chunks
        packed = workers > 1 or executor != "local"
        provenance = builder.provenance(f)
        outputs = _open_outputs(stack, f, src, dst, options, provenance, zarr_path, image_codec,
                                centred_source, packed, lerobot_path, lerobot_settings)
        outputs.placements = _ResetPlacements(builder.env_args, str(src))
        packing = None
        if packed:  # local workers hand over each demo as a file in a scratch directory
            parts = str(stack.enter_context(scratch_directory())) if executor == "local" else None
            packing = Packing(centred=outputs.centred is not None, arrays=outputs.want_arrays, parts=parts)
        demos = stack.enter_context(contextlib.closing(mirrored_demos(
            builder, f, workers, want_original=outputs.want_original, executor=executor, ray_address=ray_address,
            packing=packing)))  # closed first: no worker still writes when the scratch directory goes
        for demo in progress_bar(demos, desc="mirror", total=len(builder.names), enabled=progress):
            steps += outputs.add(*demo)
        provenance["source_digest"] = outputs.source_digest()
        provenance["env_args"] = outputs.placements.provenance()
        outputs.set_provenance(provenance)
        _finish(f, outputs.data, provenance, outputs.placements.env_args_json(f["data"].attrs.get("env_args")))
        if outputs.centred is not None:  # the source's env_args, unchanged
            _finish(f, outputs.centred, {**{k: v for k, v in provenance.items() if k != "env_args"},
                                         "kind": "centred source"})
    return {"input": str(src), "output": str(dst), "demos": len(builder.names), "steps": steps,
            "keys": len(builder.roles),
            "images": sorted(k for k, r in builder.roles.items()
                             if r != "drop" and k.endswith(("_image", "_depth"))),
            "seconds": round(time.perf_counter() - t0, 3),
            "workers": workers, "workers_note": workers_note,
            "camera_check": provenance["camera_check"], "plane": provenance["plane"],
            "zarr": str(zarr_path) if zarr_path else None,
            "lerobot": str(lerobot_path) if lerobot_path else None,
            "centred_source": str(centred_source) if centred_source else None}
