"""`mirrorgen validate` (static side): is a twin file internally consistent, and is it the twin
of its source?

No simulator is needed. Checks, per demo:

* ``lengths``: every dataset has ``num_samples`` rows (the rows of ``actions``);
* ``finite``: no NaN/Inf in float datasets;
* ``unit_quats``: ``obs|next_obs/robot0_eef_quat`` and the quaternion components of
  ``obs/object`` (from :mod:`mirrorgen.scene.object_state`'s layout, when the environment has one)
  have norm 1;
* ``kinematics``: forward kinematics of ``states`` in the twin's own ``model_file`` reproduce
  ``obs/robot0_eef_pos`` (grip site) within 1 mm and ``obs/robot0_eef_quat`` (hand body)
  within 1 deg, with the sign of MuJoCo's ``xquat`` (``q`` and ``-q`` are one rotation but two
  different inputs to a policy);

and for the file: ``provenance`` (``data.attrs["mirrorgen"]`` with the keys the twin must carry).
With a source file: ``source_digest`` (the twin names exactly this source) and ``relations``
(re-mirroring each source demo with :class:`mirrorgen.mirror.builder.TwinBuilder` gives the twin's
arrays to 1e-6, integer/image arrays exactly, and the same ``model_file``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.io import dataset
from mirrorgen.io.content_digest import source_matches
from mirrorgen.io.hdf5 import datasets, decode, read_provenance
from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder
from mirrorgen.mirror.roles import ROLES, RoleRegistry
from mirrorgen.progress import progress_bar
from mirrorgen.scene.mjcf import kinematic_model
from mirrorgen.scene.object_state import load_object_layout
from mirrorgen.scene.states import set_qpos_of_state

_DEFAULT_ROLES = RoleRegistry()

PROVENANCE_KEYS = ("plane", "tool_normals", "joint_signs", "q_ref", "roles", "source_digest")
#: a two-arm twin's: its joint map is ``two_arm.joint_partners`` (:mod:`mirrorgen.mirror.two_arm`)
TWO_ARM_PROVENANCE_KEYS = ("plane", "two_arm", "q_ref", "roles", "source_digest")
GRIP_SITE = "gripper0_grip_site"
HAND_BODY = "robot0_right_hand"
QUAT_TOL = 1e-3
FLOAT_TOL = 1e-6
FK_POS_TOL_MM = 1.0
FK_ROT_TOL_DEG = 1.0
#: object-layout component kinds that are quaternions
_QUAT_KINDS = ("world_quat", "eef_frame_quat")


class ValidationFailed(MirrorgenError):
    """A twin that failed validation (exit 1); ``report`` holds every finding."""

    exit_code = 1

    def __init__(self, message: str, report: dict | None = None, **kw):
        self.report = report
        super().__init__(message, **kw)


class BelowSuccessRate(MirrorgenError):
    """Replay success rate below ``--min-success-rate`` (exit 3)."""

    exit_code = 3


@dataclass
class Findings:
    """Check results: per check name, how many demos passed and the first failures."""

    checks: dict[str, dict[str, Any]] = field(default_factory=dict)
    failures: list[dict[str, Any]] = field(default_factory=list)

    def ok(self, check: str, **metrics: float) -> None:
        c = self.checks.setdefault(check, {"passed": 0, "failed": 0})
        c["passed"] += 1
        for k, v in metrics.items():
            c[k] = max(c.get(k, 0.0), float(v))

    def fail(self, check: str, message: str, demo: str | None = None, key: str | None = None, **metrics) -> None:
        c = self.checks.setdefault(check, {"passed": 0, "failed": 0})
        c["failed"] += 1
        for k, v in metrics.items():
            c[k] = max(c.get(k, 0.0), float(v))
        self.failures.append({"check": check, "demo": demo, "key": key, "message": message})


def _quat_angle_deg(q_wxyz: np.ndarray, p_xyzw: np.ndarray) -> np.ndarray:
    p_wxyz = p_xyzw[:, [3, 0, 1, 2]]
    dot = np.abs(np.sum(q_wxyz * p_wxyz, axis=1)) / (
        np.linalg.norm(q_wxyz, axis=1) * np.linalg.norm(p_wxyz, axis=1))
    return np.degrees(2 * np.arccos(np.clip(dot, -1.0, 1.0)))


class _Kinematics:
    """FK of robosuite states in one model_file (cached per XML)."""

    def __init__(self):
        self._cache: dict[int, tuple] = {}

    def get(self, xml: str):
        key = hash(xml)
        if key not in self._cache:
            m = kinematic_model(xml)
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY)
            self._cache = {key: (m, mujoco.MjData(m), sid, bid)}  # one model at a time
        return self._cache[key]

    def eef(self, xml: str, states: np.ndarray, substep_before: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Grip-site positions and hand ``xquat`` (wxyz) of each state, or with ``substep_before``
        one physics step before it (:func:`mirrorgen.scene.states.set_qpos_of_state`)."""
        m, d, sid, bid = self.get(xml)
        if sid < 0 or bid < 0:
            raise MirrorgenError(f"model_file has no {GRIP_SITE if sid < 0 else HAND_BODY}", key="model_file")
        if states.shape[1] != 1 + m.nq + m.nv:
            raise MirrorgenError(f"states have {states.shape[1]} columns, model_file needs {1 + m.nq + m.nv}",
                                 key="states")
        pos = np.empty((len(states), 3))
        quat = np.empty((len(states), 4))
        for t, s in enumerate(states):
            set_qpos_of_state(m, d, s, substep_before=substep_before)
            mujoco.mj_kinematics(m, d)
            pos[t] = d.site_xpos[sid]
            quat[t] = d.xquat[bid]
        return pos, quat


def _object_quat_slices(env_name: str) -> list[tuple[str, slice]]:
    try:
        layout = load_object_layout(env_name)
    except Exception:  # unknown environment: the object quaternions are not checked
        return []
    return [(c.name, c.slice) for c in layout.components if c.kind in _QUAT_KINDS and c.width == 4]


def _per_step(path: str) -> bool:
    """Whether ``path`` has one row per step by its default role (MimicGen's ``src_demo_inds``
    is a value of the whole demo)."""
    role = _DEFAULT_ROLES.role_of(path)
    return role is None or role == "drop" or ROLES[role].per_step


def _check_rows(grp: h5py.Group, name: str, findings: Findings) -> tuple[dict[str, np.ndarray], bool]:
    """``lengths`` and ``finite``; the demo's float arrays, and whether its lengths agree."""
    T = int(grp["actions"].shape[0])
    bad_len = None
    if "num_samples" in grp.attrs and int(grp.attrs["num_samples"]) != T:
        bad_len = ("num_samples", f"num_samples = {int(grp.attrs['num_samples'])} but actions has {T} rows")
    arrays: dict[str, np.ndarray] = {}
    bad_finite = None
    for path, ds in datasets(grp):
        if bad_len is None and _per_step(path) and (ds.ndim == 0 or ds.shape[0] != T):
            bad_len = (path, f"has {ds.shape[0] if ds.ndim else 0} rows but actions has {T}")
        if ds.dtype.kind == "f":
            x = ds[()]
            arrays[path] = x
            if bad_finite is None and not np.all(np.isfinite(x)):
                bad_finite = (path, f"non-finite value at step {int(np.argwhere(~np.isfinite(x))[0][0])}")
    for check, bad in (("lengths", bad_len), ("finite", bad_finite)):
        if bad:
            findings.fail(check, bad[1], name, bad[0])
        else:
            findings.ok(check)
    return arrays, bad_len is None


def _check_unit_quats(arrays: dict[str, np.ndarray], name: str, findings: Findings,
                      quat_slices: list[tuple[str, slice]]) -> None:
    worst, where = 0.0, None
    for group in ("obs", "next_obs"):
        candidates = [(f"{group}/robot0_eef_quat", slice(0, 4))]
        candidates += [(f"{group}/object", sl) for _, sl in quat_slices]
        for path, sl in candidates:
            x = arrays.get(path)
            if x is None or x.ndim != 2 or x.shape[1] < sl.stop:
                continue
            err = np.abs(np.linalg.norm(x[:, sl], axis=1) - 1.0)
            if err.size and np.nanmax(err) > worst:
                worst, where = float(np.nanmax(err)), (path, int(np.nanargmax(err)))
    if worst > QUAT_TOL:
        findings.fail("unit_quats", f"quaternion at step {where[1]} has norm error {worst:.4g}", name, where[0],
                      max_norm_error=worst)
    else:
        findings.ok("unit_quats", max_norm_error=worst)


def _check_kinematics(xml: str, arrays: dict[str, np.ndarray], name: str, findings: Findings,
                      kin: _Kinematics) -> None:
    """Forward kinematics of ``states`` against the eef observations, signs included."""
    states, pos_obs, quat_obs = (arrays.get(k) for k in ("states", "obs/robot0_eef_pos", "obs/robot0_eef_quat"))

    def gaps(substep_before: bool):
        pos, quat = kin.eef(xml, states, substep_before)
        return (float(np.max(np.linalg.norm(pos - pos_obs, axis=1))) * 1000.0,
                float(np.max(_quat_angle_deg(quat, quat_obs))),
                np.flatnonzero(np.sum(quat * quat_obs[:, [3, 0, 1, 2]], axis=1) < 0))

    def fine(g) -> bool:
        return g[0] <= FK_POS_TOL_MM and g[1] <= FK_ROT_TOL_DEG and not g[2].size

    try:
        g, behind = gaps(False), 0
        if g[0] > 1e-3:  # not to the micrometre: observations from robosuite's env.step (MimicGen's generated files)?
            before = gaps(True)
            if fine(before) and before[0] < g[0]:
                g, behind = before, 1
    except MirrorgenError as exc:
        findings.fail("kinematics", exc.message, name, exc.key)
        return
    dpos, drot, flipped = g
    if not fine(g):
        what = (f"grip site FK is {dpos:.2f} mm from obs/robot0_eef_pos" if dpos > FK_POS_TOL_MM else
                f"hand FK is {drot:.2f} deg from obs/robot0_eef_quat" if drot > FK_ROT_TOL_DEG else
                f"obs/robot0_eef_quat is -q of the hand's xquat in its own state at {flipped.size} steps "
                f"(first {int(flipped[0])}): the same rotation, but not what robosuite reports")
        findings.fail("kinematics", what, name, "obs/robot0_eef_pos" if dpos > FK_POS_TOL_MM else
                      "obs/robot0_eef_quat", max_pos_mm=dpos, max_rot_deg=drot, sign_flips=int(flipped.size))
    else:
        findings.ok("kinematics", max_pos_mm=dpos, max_rot_deg=drot, sign_flips=0,
                      physics_steps_behind_states=behind)


def _check_demo(grp: h5py.Group, name: str, findings: Findings, kin: _Kinematics,
                quat_slices: list[tuple[str, slice]]) -> None:
    if "actions" not in grp:
        findings.fail("lengths", "demo has no actions", name, "actions")
        return
    arrays, lengths_agree = _check_rows(grp, name, findings)
    _check_unit_quats(arrays, name, findings, quat_slices)
    xml = dataset.model_xml(grp, required=False)
    needed = ("states", "obs/robot0_eef_pos", "obs/robot0_eef_quat")
    if xml and lengths_agree and all(arrays.get(k) is not None for k in needed):
        _check_kinematics(xml, arrays, name, findings, kin)


def _options_from_provenance(prov: dict[str, Any]):
    # a two-arm twin's plane is its scene's own (mirrorgen.mirror.two_arm), not a setting
    plane = (prov.get("plane") or {}) if "two_arm" not in prov else {}
    centre = prov.get("centre") or None
    return MirrorOptions(normal=tuple(plane["normal"]) if "normal" in plane else None,
                         point=tuple(plane["point"]) if "point" in plane else None,
                         camera=(prov.get("camera_check") or {}).get("camera", "agentview"),
                         rules=tuple(prov.get("rules") or ()), drop=tuple(prov.get("dropped") or ()),
                         recentre=bool(prov.get("recentre")),
                         centre=centre.get("camera") if isinstance(centre, dict) else None,
                         arm="mirror_image" if prov.get("arm_mirror") == "mirror_image" else "auto")


def _compare_with_source(twin: h5py.File, src_path: Path, prov: dict[str, Any], names: list[str],
                         findings: Findings, progress: bool) -> None:
    same, digest = source_matches(src_path, str(prov.get("source_digest")))
    if not same:
        findings.fail("source_digest", f"the twin was made from {prov.get('source_digest')}, "
                      f"{src_path.name} is {digest}", key="data.attrs['mirrorgen']")
    else:
        findings.ok("source_digest")
    builder = TwinBuilder(src_path, _options_from_provenance(prov))
    with dataset.open_dataset(src_path) as src:
        builder.plan(src)
        src_names = builder.names
        if sorted(src_names) != sorted(names):
            missing = sorted(set(src_names) ^ set(names))
            findings.fail("relations", f"demo names differ from the source's (e.g. {missing[:3]})")
        for name in progress_bar([n for n in names if n in src_names], desc="validate", enabled=progress):
            arrays, attrs = builder.mirror_demo(src["data"][name], name)
            _compare_demo(twin["data"][name], name, arrays, attrs, findings)


def _compare_demo(grp: h5py.Group, name: str, arrays: dict[str, np.ndarray], attrs: dict[str, Any],
                  findings: Findings) -> None:
    """``relations``: the twin's demo against the re-mirrored source demo."""
    worst, bad = 0.0, None
    for path, expected in arrays.items():
        if path not in grp:
            bad = bad or (path, "missing in the twin")
            continue
        got = grp[path][()]
        if got.shape != expected.shape:
            bad = bad or (path, f"shape {got.shape}, re-mirrored source gives {expected.shape}")
            continue
        if expected.dtype.kind == "f":
            err = float(np.max(np.abs(got.astype(np.float64) - expected))) if got.size else 0.0
            worst = max(worst, err)
            if not err <= FLOAT_TOL:
                bad = bad or (path, f"differs from the re-mirrored source by {err:.3g}")
        elif not np.array_equal(got, expected):
            bad = bad or (path, "differs from the re-mirrored source (exact comparison)")
    extra = [p for p, _ in datasets(grp) if p not in arrays]
    if extra and bad is None:
        bad = (extra[0], "not produced by mirroring the source")
    if bad is None and decode(grp.attrs.get("model_file")) != attrs.get("model_file"):
        bad = ("model_file", "differs from the mirrored source model_file")
    if bad:
        findings.fail("relations", bad[1], name, bad[0], max_abs_error=worst)
    else:
        findings.ok("relations", max_abs_error=worst)


def validate_file(twin_path: str | Path, source: str | Path | None = None, *,
                  progress: bool = True) -> dict[str, Any]:
    """Check ``twin_path`` (and its relation to ``source``). Returns the report dict;
    ``report["ok"]`` is False if anything failed (the CLI exits 1)."""
    t0 = time.perf_counter()
    twin_path = Path(twin_path)
    findings = Findings()
    with dataset.open_dataset(twin_path) as f:
        names = dataset.require_demos(f, str(twin_path))
        prov = read_provenance(f)
        if prov is None:
            raise ValidationFailed("not a mirrorgen twin: data.attrs['mirrorgen'] (provenance JSON) is missing "
                                   "or unreadable", file=str(twin_path), hint="twins are written by mirrorgen mirror")
        missing = [k for k in (TWO_ARM_PROVENANCE_KEYS if "two_arm" in prov else PROVENANCE_KEYS) if k not in prov]
        if missing:
            findings.fail("provenance", f"data.attrs['mirrorgen'] lacks {', '.join(missing)}")
        else:
            findings.ok("provenance")
        args = dataset.env_args(f, str(twin_path))
        quat_slices = _object_quat_slices(args["env_name"])
        kin = _Kinematics()
        for name in progress_bar(names, desc="check", enabled=progress):
            _check_demo(f["data"][name], name, findings, kin, quat_slices)
        if source is not None:
            _compare_with_source(f, Path(source), prov, names, findings, progress)
    return {
        "file": str(twin_path), "source": str(source) if source is not None else None,
        "ok": not findings.failures, "demos": len(names), "env_name": args["env_name"],
        "checks": findings.checks, "failures": findings.failures,
        "tolerances": {"float": FLOAT_TOL, "quat_norm": QUAT_TOL, "fk_pos_mm": FK_POS_TOL_MM,
                       "fk_rot_deg": FK_ROT_TOL_DEG},
        "seconds": round(time.perf_counter() - t0, 3),
    }


def summary_lines(report: dict[str, Any]) -> list[str]:
    """A readable summary of :func:`validate_file`'s report."""
    lines = [f"{report['file']}: {report['demos']} demos, {'OK' if report['ok'] else 'FAILED'}"]
    for check, c in report["checks"].items():
        extra = ", ".join(f"{k}={v:.3g}" for k, v in c.items() if k not in ("passed", "failed"))
        lines.append(f"  {check:14s} {'ok ' if not c['failed'] else 'FAIL'} {c['passed']} passed, "
                     f"{c['failed']} failed" + (f" ({extra})" if extra else ""))
    for fl in report["failures"][:10]:
        where = ": ".join(p for p in (fl["demo"] and f"demo {fl['demo']}", fl["key"] and f"key {fl['key']}") if p)
        lines.append(f"  - {fl['check']}: {where + ': ' if where else ''}{fl['message']}")
    if len(report["failures"]) > 10:
        lines.append(f"  ... {len(report['failures']) - 10} more failures in the report")
    return lines


def first_failure_line(report: dict[str, Any]) -> str:
    fl = report["failures"][0]
    n = len(report["failures"])
    where = ": ".join(p for p in (fl["demo"] and f"demo {fl['demo']}", fl["key"] and f"key {fl['key']}") if p)
    return (f"validation failed ({fl['check']}): {where + ': ' if where else ''}{fl['message']}"
            + (f" (+{n - 1} more failures)" if n > 1 else ""))
