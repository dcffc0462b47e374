"""Mirror a file demo by demo: :class:`TwinBuilder` plans the whole file, then mirrors demos.

``plan()`` checks everything it can before anything is written (schema, links, a role for
every key, the object layout, the ``--recentre`` reference frame); ``mirror_demo()`` then
reads one demo, applies each key's rule and returns the twin's arrays and attributes. Memory
is bounded by the largest demo.
"""
from __future__ import annotations

import dataclasses
import hashlib
from concurrent.futures import CancelledError, Future
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mirrorgen import __version__
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.controller_targets import osc_targets
from mirrorgen.geometry.poses import mirror_pose_matrices, pose_matrices
from mirrorgen.geometry.recentre import recentred_vectors, reference_frame
from mirrorgen.geometry.rotations import quat_xyzw_to_matrix
from mirrorgen.io import dataset
from mirrorgen.io.dataset import RECENTRED_KEYS
from mirrorgen.io.hdf5 import DemoTree, check_links, check_loadable, dataset_paths, json_attr, read_whole
from mirrorgen.mirror.frames import DemoContext, SceneFrames, frames_at_reference, resolve_plane
from mirrorgen.mirror.roles import ROLES, RoleRegistry
from mirrorgen.mirror.rules import centred, first_action_in_twin_world, flip_width
from mirrorgen.scene.centring import camera_from_model, centring_shift
from mirrorgen.scene.model import SceneModel
from mirrorgen.mirror.layouts import derivable, resolve_layouts, resolve_two_arm_layout
from mirrorgen.scene.derived_layout import fixed_body_normals
from mirrorgen.scene.states import mirror_model_xml, object_symmetry_normals


@dataclass
class MirrorOptions:
    """What the user chose (CLI flags / config file)."""

    normal: tuple[float, float, float] | None = None
    point: tuple[float, float, float] | None = None
    camera: str = "agentview"
    rules: tuple[str, ...] = ()
    drop: tuple[str, ...] = ()
    overwrite: bool = False
    object_layout: str | None = None
    recentre: bool = False
    centre: str | None = None  # camera whose images are rolled so the initial TCP is centred
    arm: str = "auto"  # mirrorgen.scene.model.ARM_MODES: joint map / IK, or the robot's mirror image


def _arm_mirror_note(scene: SceneModel) -> str | None:
    """What the provenance says about how the twin's arm was made (None for a joint map)."""
    if scene.arm_mirror == "mirror_image":
        return ("the twin's model_file holds the mirror image of the whole robot (marked in its XML), joint values "
                "kept: states, observations and flipped images agree exactly; the twin's robot is a mirror image")
    if scene.ik_reason is None:
        return None
    return (f"{scene.ik_reason}; arm joints from IK of the mirrored grip-site pose (demo attrs "
            "mirrorgen_ik_error_mm / _deg); the flipped images show a mirror-image arm its states do not hold")


def standard_replay_note(scene: SceneModel) -> str | None:
    """What a standard replay (an env built from ``env_args``: robomimic's ``playback_dataset``,
    MimicGen) does with the twin, where the twin of ``init_qpos`` is another posture (IK arms; a joint
    map about a ``q_ref`` far from ``init_qpos``); None where it is its own twin."""
    if scene.arm_mirror == "mirror_image" or not (scene.arm_mirror == "ik" or scene.reference_moved):
        return None
    return ("the twin of init_qpos is another posture: a standard replay (robomimic's playback_dataset, MimicGen, "
            "an env built from env_args) starts robosuite's OSC at init_qpos and holds init_qpos in its null space, "
            "so the twin leaves its path (docs/tasks.md, robomimic's own playback: the Jaco's twins 0 of 2, up to "
            "239 mm off; the UR5e's and the Kinova3's succeed); mirrorgen validate --replay starts it in its own "
            "world (demo attr mirrorgen_first_action), and --arm mirror-image makes a twin any replay reproduces")


def site_poses(eef_pos: np.ndarray, eef_quat_xyzw: np.ndarray, frames: SceneFrames) -> np.ndarray:
    """World-from-site poses from robosuite's observations (site position, hand quaternion)."""
    return pose_matrices(eef_pos, quat_xyzw_to_matrix(eef_quat_xyzw) @ frames.hand_to_site)


def recentred_arrays(arrays: dict[str, np.ndarray], frames: SceneFrames, ref, space: dataset.ActionSpace,
                     controller_config) -> dict[str, np.ndarray]:
    """``--recentre`` keys of one demo from its (original or mirrored) arrays."""
    out = {}
    for group in ("obs", "next_obs"):
        if f"{group}/robot0_eef_pos" in arrays:
            X = site_poses(arrays[f"{group}/robot0_eef_pos"], arrays[f"{group}/robot0_eef_quat"], frames)
            if group == "obs":
                X_obs = X
            out[f"{group}/robot0_eef_pose_recentred"] = recentred_vectors(X, X, ref)["pose"]
    actions = arrays["actions"]
    targets = osc_targets(X_obs[:, :3, 3], X_obs[:, :3, :3], actions, controller_config)
    v = recentred_vectors(X_obs, targets, ref)
    grip = actions[:, space.arm_dims:]
    out["actions_recentred_delta"] = np.concatenate([v["delta"], grip], axis=1)
    out["actions_recentred_relative"] = np.concatenate([v["relative"], grip], axis=1)
    return out


@dataclass
class MirroredDemo:
    """One mirrored demo: the twin's ``arrays`` (HDF5 path -> values) and ``attrs``; the
    source's ``original`` arrays when asked for; ``source``, every source dataset as read
    (path -> values exactly as stored, for :func:`mirrorgen.io.content_digest.demo_digest`);
    ``tree``, the source demo's members, opened once, for the writer and the digest."""

    name: str
    arrays: dict[str, np.ndarray]
    attrs: dict[str, Any]
    original: dict[str, np.ndarray] | None
    source: dict[str, np.ndarray]
    tree: DemoTree


class DemoReader:
    """A demo's datasets, each read whole once and checked (numbers, ``T`` rows, loadable, finite)."""

    def __init__(self, grp: h5py.Group, file: str, demo: str, T: int, tree: DemoTree | None = None,
                 preread: dict[str, Future] | None = None):
        self.grp, self.file, self.demo, self.T = grp, file, demo, T
        self.tree = tree or DemoTree(grp)  # every member opened once, shared with the writer and the digest
        self.preread = preread or {}  # path -> Future of its array, read ahead (mirrorgen.io.prefetch)
        self.cache: dict[str, np.ndarray] = {}

    def __call__(self, path: str, *, per_step: bool = True) -> np.ndarray:
        """``path`` read whole; ``per_step=False``: a value of the whole demo, whose rows need
        not be the demo's steps."""
        if path not in self.cache:
            self.cache[path] = self._load(path, per_step)
        return self.cache[path]

    def head(self, path: str, steps: int) -> np.ndarray:
        """The first ``steps`` rows of ``path``, checked as :meth:`__call__` checks the whole
        (its shape from the file's metadata); not cached, as it is not the whole."""
        return self._finite(path, self._checked(path)[:steps])

    def _error(self, path: str, message: str, hint: str | None = None) -> MirrorgenError:
        return MirrorgenError(message, file=self.file, demo=self.demo, key=path, hint=hint)

    def _read_ahead(self, path: str) -> np.ndarray | None:
        """The array read ahead for ``path``, or None (not read ahead, or the read failed:
        h5py reads it again and reports what is wrong)."""
        future = self.preread.pop(path, None)
        if future is None:
            return None
        try:
            return future.result()
        except (OSError, CancelledError):
            return None

    def _checked(self, path: str, per_step: bool = True) -> h5py.Dataset:
        ds = self.tree.get(path)
        if not isinstance(ds, h5py.Dataset):
            raise self._error(path, "needed by its sibling key but missing")
        # the ID's dtype (h5py's own property costs more); the Dataset's shape, which a read-only
        # file caches (the read-ahead asked it already)
        dtype, shape = ds.id.dtype, ds.shape
        if dtype.kind not in "fiub":
            raise self._error(path, f"unsupported dtype {dtype} (expected numbers)")
        if per_step and (not shape or shape[0] != self.T):
            raise self._error(path, f"has {shape[0] if shape else 0} rows but actions has {self.T}",
                              hint="lengths of a demo's keys must agree")
        check_loadable(shape, dtype, self.file, self.demo, path)
        return ds

    def _load(self, path: str, per_step: bool = True) -> np.ndarray:
        ds = self._checked(path, per_step)
        try:
            x = self._read_ahead(path)
            if x is None:
                x = read_whole(ds)
        except MemoryError:
            raise self._error(path, f"too large to load ({ds.size * ds.dtype.itemsize / 2**30:.1f} GiB)") from None
        return self._finite(path, x)

    def _finite(self, path: str, x: np.ndarray) -> np.ndarray:
        if x.dtype.kind == "f" and not np.isfinite(x).all():
            step = int(np.argwhere(~np.isfinite(x))[0][0])
            raise self._error(path, f"non-finite value (NaN/Inf) at step {step}")
        return x


class TwinBuilder:
    """Mirror one file demo by demo. ``plan()`` checks everything it can before any writing."""

    def __init__(self, src: str | Path, options: MirrorOptions):
        self.src = Path(src)
        self.file = str(self.src)
        self.options = options
        self.registry = RoleRegistry.from_options(options.rules, options.drop)
        self._scenes: dict[str, SceneFrames] = {}
        self._roles_seen: dict[str, str] = {}
        self.layouts: dict[str, Any] = {}
        self.reference = None
        self._two_arm: dict[str, Any] = {}   # a two-arm file: model_file digest -> (TwoArmScene, camera check)

    # -- planning ----------------------------------------------------------------------------
    def plan(self, f: h5py.File, *, reference=None) -> dict[str, Any]:
        """Check the whole file's schema and roles; ``reference`` skips recomputing the
        ``--recentre`` frame (workers get the parent's)."""
        names = dataset.require_demos(f, self.file)
        self.env_args = dataset.env_args(f, self.file)
        self.space = dataset.action_space(self.env_args, self.file)
        if self.two_arm:
            self._check_two_arm_options()
        self._check_top_level(f, names)
        roles: dict[str, str] = {}
        for name in names:
            roles.update(self._plan_demo(f["data"][name], name))
        self.names, self.roles = names, roles
        self._resolve_layouts(f)
        if self.options.recentre:
            self.reference = reference if reference is not None else self.reference_frame(f)
        return {"demos": len(names), "roles": roles}

    @property
    def two_arm(self) -> bool:
        """Whether the file is a two-arm task's (:mod:`mirrorgen.mirror.two_arm`)."""
        return getattr(self, "space", None) is not None and self.space.robots == 2

    def _check_two_arm_options(self) -> None:
        opts = self.options
        used = [flag for flag, on in (("--normal/--point", opts.normal is not None or opts.point is not None),
                                      ("--recentre", opts.recentre), ("--centre", bool(opts.centre)),
                                      ("--object-layout", bool(opts.object_layout)),
                                      ("--arm mirror-image", opts.arm != "auto")) if on]
        if used:
            raise MirrorgenError(f"{', '.join(used)} not supported for two-arm files yet", file=self.file,
                                 key="env_args")

    def _check_top_level(self, f: h5py.File, names: list[str]) -> None:
        for top in f.keys():
            if top not in ("data", "mask"):
                raise MirrorgenError(f"unexpected top-level entry {top!r}", file=self.file, key=top,
                                     hint="mirrorgen mirrors robomimic files (data/, mask/)")
        extra = [k for k in f["data"].keys() if k not in names]
        if extra:
            raise MirrorgenError(f"unexpected entries under data/: {extra[:5]}", file=self.file,
                                 key=f"data/{extra[0]}")

    def _plan_demo(self, grp, name: str) -> dict[str, str]:
        """One demo's checks before writing; the role of each of its keys."""
        file = self.file
        if not isinstance(grp, h5py.Group):
            raise MirrorgenError("demo is not a group", file=file, demo=name)
        soft_links = check_links(grp, file, name)
        dataset.actions_rows(grp, file=file, demo=name)
        if not isinstance(grp.get("obs"), h5py.Group):
            raise MirrorgenError("demo has no obs group", file=file, demo=name, key="obs",
                                 hint="robomimic demos keep their observations in obs/")
        if "model_file" not in grp.attrs and "states" in grp:
            raise MirrorgenError("demo has states but no model_file attribute", file=file, demo=name,
                                 key="model_file", hint="re-record it, or --drop states")
        roles = {}
        for path in dataset_paths(grp, soft_links):  # demos share their keys: look each up once
            if path not in self._roles_seen:
                self._roles_seen[path] = self._role(path, grp, name)
            roles[path] = self._roles_seen[path]
        return roles

    def _role(self, path: str, grp: h5py.Group, demo: str) -> str:
        """The key's role; a low-dim key without one is identified from the scene (``derived``)."""
        role = self.registry.role_of(path)
        if self.two_arm:
            return self._two_arm_role(path, role, demo)
        if role is None and derivable(path, grp[path]):
            return "derived"
        return self.registry.require(path, file=self.file, demo=demo)

    def _two_arm_role(self, path: str, role: str | None, demo: str) -> str:
        """A two-arm key's role: ``--drop`` / ``--rule KEY=unchanged`` as given, else the two-arm rule."""
        user = dataclasses.replace(self.registry, defaults=()).role_of(path)
        if user in ("drop", "unchanged"):
            return user
        if user is not None:
            raise MirrorgenError(f"--rule {path}={user}: two-arm files take --drop or --rule KEY=unchanged only",
                                 file=self.file, demo=demo, key=path)
        from mirrorgen.mirror.two_arm import two_arm_role  # two-arm code loads for two-arm files only

        found = two_arm_role(path)
        if found is None:
            raise MirrorgenError("no two-arm rule for this key", file=self.file, demo=demo, key=path,
                                 hint="--drop it, or --rule KEY=unchanged if it does not change under the mirror")
        return found

    def planned(self) -> dict[str, Any]:
        """The checked plan, for workers (:meth:`adopt`)."""
        return {"names": self.names, "roles": self.roles, "env_args": self.env_args, "space": self.space,
                "reference": self.reference, "layouts": self.layouts}

    def adopt(self, f: h5py.File, planned: dict[str, Any]) -> None:
        """Take the parent's plan instead of :meth:`plan`, which reads every demo's metadata
        again (O(demos) in every worker). The demo names are still checked, so a worker that
        sees a different file (a Ray node) fails cleanly."""
        if dataset.demo_names(f) != planned["names"]:
            raise MirrorgenError("a worker sees other demos in the input than the driver (the file changed, or "
                                 "differs on this node)", file=self.file)
        self.names, self.roles = planned["names"], planned["roles"]
        self.env_args, self.space, self.reference = planned["env_args"], planned["space"], planned["reference"]
        self.layouts = planned["layouts"]

    def reference_frame(self, f: h5py.File):
        """``--recentre``: one reference frame for the dataset, from the initial site poses of
        all demos *and their twins*. The union is mirror-symmetric, so its mean pose is an
        exact fixed point and the alignment's flip equals the robot's own (``RHO`` is exact)."""
        if self.two_arm:
            raise MirrorgenError("--recentre is not supported for two-arm files yet", file=self.file)
        poses, frames = [], None
        for name in self.names:
            grp = f["data"][name]
            for key in ("obs/robot0_eef_pos", "obs/robot0_eef_quat"):
                if key not in grp:
                    raise MirrorgenError("--recentre needs the end-effector observations", file=self.file,
                                         demo=name, key=key)
            frames = self.frames_for(dataset.model_xml(grp, file=self.file, demo=name), name)
            poses.append(site_poses(grp["obs/robot0_eef_pos"][0][None], grp["obs/robot0_eef_quat"][0][None],
                                    frames)[0])
        X = np.array(poses)
        both = np.concatenate([X, mirror_pose_matrices(X, frames.plane, frames.site_flip)])
        return reference_frame(both[:, :3, 3], both[:, :3, :3], frames.plane)

    def _resolve_layouts(self, f: h5py.File) -> None:
        """The layouts of ``obs/object`` and of the ``derived`` keys (:mod:`mirrorgen.mirror.layouts`)."""
        self.layouts = {}
        try:
            self.layouts = (resolve_two_arm_layout(self, f, self.two_arm_scene_for) if self.two_arm
                            else resolve_layouts(self, f, self._context))
        except MirrorgenError as exc:
            raise exc.at(file=self.file) from None

    def frames_for(self, xml: str, demo: str) -> SceneFrames:
        """The frames of the scene ``xml`` (analysed once per distinct ``model_file``)."""
        key = hashlib.blake2b(xml.encode("utf-8", "replace"), digest_size=16).hexdigest()
        if key not in self._scenes:
            try:
                scene = SceneModel.from_xml(xml, arm=self.options.arm)
                plane = resolve_plane(scene, self.options.normal, self.options.point)
                self._scenes[key] = frames_at_reference(scene, plane, self.options.camera, xml)
            except MirrorgenError as exc:
                raise exc.at(file=self.file, demo=demo, key="model_file") from None
        return self._scenes[key]

    def provenance(self, f: h5py.File) -> dict[str, Any]:
        """What the twin records about how it was made (``data.attrs["mirrorgen"]``)."""
        name = self.names[0]
        if self.two_arm:
            return self._two_arm_provenance(f, name)
        first = self.frames_for(dataset.model_xml(f["data"][name], file=self.file, demo=name), name)
        opts, ref = self.options, self.reference
        return {
            "mirrorgen_version": __version__,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "source_file": self.src.name,
            "source_digest": None,  # the content digest, known once every demo is read (mirror_file)
            "source_mirrorgen": json_attr(f["data"].attrs.get("mirrorgen")),
            "plane": {"normal": first.plane.normal.tolist(), "point": first.plane.point.tolist()},
            "camera_check": first.camera_check,
            "tool_normals": {"grip_site": first.site_normal.tolist(), "hand": first.hand_normal.tolist()},
            "joint_signs": first.scene.joint_signs.tolist(),
            "arm_mirror": first.scene.arm_mirror,
            "arm_mirror_note": _arm_mirror_note(first.scene),
            "standard_replay_note": standard_replay_note(first.scene),
            "q_ref": np.asarray(first.scene.q_ref).tolist(),
            "action_space": self.space.name,
            "rules": list(opts.rules), "dropped": list(opts.drop),
            "roles": dict(sorted(self.roles.items())),
            "chiral_objects": list(first.scene.chiral_objects),
            "mirror_images": first.scene.mirror_image_info(),
            "centre": None if not opts.centre else {
                "camera": opts.centre, "shift_attr": "mirrorgen_centre_shift",
                "rule": "images rolled by the per-demo shift (initial TCP on the centre column), strip filled "
                        "with 0, then flipped"},
            "recentre": None if ref is None else {
                "F": ref.F.tolist(), "Q": ref.Q.tolist(), "C": ref.C.tolist(),
                "frame": "grip site (OSC control frame); reference from the initial poses of all demos and twins",
                "keys": list(RECENTRED_KEYS)},
        }

    def two_arm_scene_for(self, xml: str, demo: str):
        """A two-arm file's (TwoArmScene, camera check) for ``xml``, across the image flip's plane
        when the file has images, else the arms' shared sagittal plane (analysed once per scene)."""
        from mirrorgen.mirror.two_arm import plane_kind_for, two_arm_scene

        key = hashlib.blake2b(xml.encode("utf-8", "replace"), digest_size=16).hexdigest()
        if key not in self._two_arm:
            try:
                kind = plane_kind_for(p for p, r in self.roles.items() if r != "drop")
                env = self.env_args.get("env_name", "")
                if kind == "exchange" and env in dataset.EXCHANGE_BREAKS_SUCCESS:
                    raise MirrorgenError(f"{env}: the images' flip exchanges the two arms, and "
                                         f"{dataset.EXCHANGE_BREAKS_SUCCESS[env]}",
                                         hint="--drop the image keys (obs/ and next_obs/) to mirror the low-dim "
                                              "data about the arms' shared sagittal plane, which maps each arm "
                                              "onto itself")
                self._two_arm[key] = two_arm_scene(xml, kind, self.options.camera)
            except MirrorgenError as exc:
                raise exc.at(file=self.file, demo=demo, key="model_file") from None
        return self._two_arm[key]

    def _two_arm_provenance(self, f: h5py.File, name: str) -> dict[str, Any]:
        scene, check = self.two_arm_scene_for(dataset.model_xml(f["data"][name], file=self.file, demo=name), name)
        opts = self.options
        return {
            "mirrorgen_version": __version__,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "source_file": self.src.name,
            "source_digest": None,
            "source_mirrorgen": json_attr(f["data"].attrs.get("mirrorgen")),
            "plane": {"normal": scene.plane.normal.tolist(), "point": scene.plane.point.tolist()},
            "two_arm": scene.plane_info(),
            "camera_check": check,
            "arm_mirror": "joint_map",
            "q_ref": [np.asarray(a.q_ref).tolist() for a in scene.arms],
            "action_space": self.space.name,
            "rules": list(opts.rules), "dropped": list(opts.drop),
            "roles": dict(sorted(self.roles.items())),
            "chiral_objects": [], "mirror_images": [], "centre": None, "recentre": None,
        }

    # -- one demo ----------------------------------------------------------------------------
    def mirror(self, grp: h5py.Group, name: str, *, with_original: bool = False, tree: DemoTree | None = None,
               preread: dict[str, Future] | None = None) -> MirroredDemo:
        """One demo mirrored: the twin's arrays and attrs, the source arrays as read (for the
        content digest), and with ``with_original`` the source arrays with the twin's keys
        (centred and re-centred as the twin's) for the zarr store and ``--centred-source``.
        Nothing is read twice. ``tree`` is the demo's walk and ``preread`` its arrays read
        ahead (:mod:`mirrorgen.io.prefetch`), when the caller has them."""
        out, attrs, ctx, read = self._mirror(grp, name, tree, preread)
        original = None
        if with_original:
            original = {p: read(p) if ctx is None else centred(read(p), ctx, p)
                        for p in out if p in grp and p not in RECENTRED_KEYS}
            if self.reference is not None:
                original.update(self.recentred(original, ctx.frames))
        return MirroredDemo(name, out, attrs, original, read.cache, read.tree)

    def mirror_demo(self, grp: h5py.Group, name: str, *, image_steps: int | None = None
                    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Mirrored arrays by path, and the demo's mirrored attrs. ``image_steps``: only that
        many first steps of each image key (a dry run: every key's rule applied to real values,
        without decompressing the demo's frames)."""
        out, attrs, _, _ = self._mirror(grp, name, image_steps=image_steps)
        return out, attrs

    def _demo_length(self, grp: h5py.Group, name: str, tree: DemoTree) -> int:
        actions = tree.datasets.get("actions")
        T = (int(actions.shape[0]) if actions is not None and actions.ndim
             else dataset.actions_rows(grp, file=self.file, demo=name))
        if "num_samples" in tree.attrs and (n := dataset.int_attr(tree, "num_samples", file=self.file,
                                                                  demo=name)) != T:
            raise MirrorgenError(f"num_samples = {n} but actions has {T} rows", file=self.file, demo=name,
                                 key="num_samples")
        return T

    def _context(self, grp: h5py.Group, name: str, xml: str, read: DemoReader) -> DemoContext:
        """The demo's :class:`DemoContext`: frames, states, object normals, ``--centre`` shift."""
        frames = self.frames_for(xml, name)
        states = read("states") if "states" in grp else None
        try:
            normals = object_symmetry_normals(states, frames.scene, frames.plane) if states is not None else {}
        except MirrorgenError as exc:
            raise exc.at(file=self.file, demo=name, key="states") from None
        images = frames.scene.mirror_image_normals
        normals = {**fixed_body_normals(frames.scene), **images, **normals}
        ctx = DemoContext(self.file, name, frames, self.space, states, normals, read,
                          self.layouts.get("obs/object"), layouts=self.layouts,
                          mirror_image_bodies=frozenset(images))
        if self.options.centre:
            ctx.centre_key, ctx.centre_shift = self.centre_shift(grp, name, xml, read)
        return ctx

    def _mirror(self, grp: h5py.Group, name: str, tree: DemoTree | None = None,
                preread: dict[str, Future] | None = None, image_steps: int | None = None):
        tree = tree or DemoTree(grp)
        read = DemoReader(grp, self.file, name, self._demo_length(grp, name, tree), tree, preread)
        xml = dataset.model_xml(read.tree, file=self.file, demo=name)
        if self.two_arm:
            return self._mirror_two_arm(grp, name, xml, read, image_steps)
        ctx = self._context(grp, name, xml, read)
        out: dict[str, np.ndarray] = {}
        first = None
        for path, ds in read.tree.datasets.items():
            role = self.roles.get(path) or self.registry.require(path, file=self.file, demo=name)
            if role == "drop":
                continue
            x = (read.head(path, image_steps) if image_steps is not None and role == "image"
                 else read(path, per_step=ROLES[role].per_step))
            if x.dtype.kind == "b" and role != "unchanged":
                raise MirrorgenError(f"boolean values, but the {role} rule needs numbers", file=self.file,
                                     demo=name, key=path, hint=f"--rule {path}=unchanged if they really are flags")
            out[path] = np.asarray(ROLES[role].rule(x, ctx, path)).astype(ds.id.dtype, copy=False)
            if role == "actions":
                first = first_action_in_twin_world(x, ctx, path)
        if self.reference is not None:
            out.update(self.recentred(out, ctx.frames))
        attrs = dict(read.tree.attrs)
        if first is not None:   # the first action in the twin's own world (validators.servo.start_in_twin_world)
            attrs["mirrorgen_first_action"] = np.asarray(first, dtype=np.float64)
        attrs["model_file"] = self._mirror_xml(xml, ctx.frames, name)
        if ctx.frames.scene.arm_mirror == "ik" and ctx.states is not None:
            ctx.mirrored_states()
            attrs["mirrorgen_arm_joints"] = "ik"   # not a joint map: see mirrorgen.scene.ik
            attrs["mirrorgen_ik_error_mm"] = float(ctx.ik_stats["ik_error_mm"])
            attrs["mirrorgen_ik_error_deg"] = float(ctx.ik_stats["ik_error_deg"])
        if self.options.centre:
            attrs["mirrorgen_centre_shift"] = int(ctx.centre_shift)
        return out, attrs, ctx, read

    def _mirror_two_arm(self, grp: h5py.Group, name: str, xml: str, read: DemoReader, image_steps: int | None):
        """A two-arm demo (:func:`mirrorgen.mirror.two_arm.mirror_two_arm_demo`); the twin's
        ``model_file`` is the source's (its fixed bodies are symmetric in place) with the bodies held in
        the hands fixed where their mirror images are (:meth:`~mirrorgen.scene.two_arm.TwoArmScene.twin_xml`)."""
        from mirrorgen.mirror.two_arm import TWO_ARM_ROLE, mirror_two_arm_demo

        scene, _ = self.two_arm_scene_for(xml, name)
        arrays, dtypes, kept = {}, {}, {}
        for path, ds in read.tree.datasets.items():
            role = self.roles.get(path) or self.registry.require(path, file=self.file, demo=name)
            if role == "drop":
                continue
            x = read.head(path, image_steps) if image_steps is not None and path.endswith("_image") else read(path)
            dtypes[path] = ds.id.dtype
            (arrays if role == TWO_ARM_ROLE else kept)[path] = x
        try:
            out = mirror_two_arm_demo(arrays, scene, flip_width, self.layouts.get("obs/object"))
        except MirrorgenError as exc:
            raise exc.at(file=self.file, demo=name) from None
        out = {p: np.asarray(v).astype(dtypes[p], copy=False) for p, v in out.items() if p in dtypes}
        out.update(kept)
        attrs = dict(read.tree.attrs)
        attrs["model_file"] = scene.twin_xml(xml)
        return out, attrs, None, read

    def centre_shift(self, grp: h5py.Group, name: str, xml: str, read) -> tuple[str, int]:
        """Column roll for ``--centre CAMERA`` in this demo (from its first TCP position)."""
        cam = self.options.centre
        key = f"{cam}_image"
        if f"obs/{key}" not in grp:
            raise MirrorgenError(f"--centre {cam}: the demo has no obs/{key}", file=self.file, demo=name,
                                 key=f"obs/{key}")
        h, w = grp[f"obs/{key}"].shape[1:3]
        try:
            camera = camera_from_model(xml, cam, int(h), int(w))
            return key, centring_shift(camera, read("obs/robot0_eef_pos")[0])
        except MirrorgenError as exc:
            raise exc.at(file=self.file, demo=name, key="model_file") from None

    def recentred(self, arrays: dict[str, np.ndarray], frames: SceneFrames) -> dict[str, np.ndarray]:
        cfg = self.env_args.get("env_kwargs", {}).get("controller_configs", {})
        return recentred_arrays(arrays, frames, self.reference, self.space, cfg)

    def _mirror_xml(self, xml: str, frames: SceneFrames, demo: str) -> str:
        try:
            return mirror_model_xml(xml, frames.scene, frames.plane)
        except MirrorgenError as exc:
            raise exc.at(file=self.file, demo=demo, key="model_file") from None
