"""Reading a dataset's ``model_file`` (MJCF) without robosuite and without its asset files.

robomimic stores the recording machine's MJCF with absolute mesh and texture paths into *that*
machine's robosuite install. Only kinematics are needed here, so :func:`kinematic_model`
compiles a copy of the XML with every file reference removed (mesh/hfield geoms become tiny
placeholder boxes, textures go). The XML is parsed with entity expansion disabled
(``defusedxml``: no XML bombs, no external entities).
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as _ET

import defusedxml.ElementTree as _DET
import mujoco

from mirrorgen.errors import MirrorgenError

__all__ = ["PLACEHOLDER", "GEOM_TYPE_NAMES", "kinematic_xml", "kinematic_model", "mesh_names_by_geom",
           "robot_name_from_meshes", "mj_name"]

# robosuite keeps each robot's meshes under models/assets/robots/<dir>/...
_ROBOT_MESH_DIRS = {"panda": "Panda", "sawyer": "Sawyer", "iiwa": "IIWA", "jaco": "Jaco",
                    "kinova3": "Kinova3", "ur5e": "UR5e"}
_ROBOT_DIR_RE = re.compile(r"(?:^|[/\\])robots[/\\]([^/\\]+)[/\\]")

_MUJOCO_MAJOR = int(mujoco.__version__.split(".")[0])

#: Half-size of the boxes that stand in for mesh / height-field geoms in the kinematic model.
PLACEHOLDER = 0.00123
_FILE_ATTRS = ("file", "fileright", "fileleft", "fileup", "filedown", "filefront", "fileback")
#: MuJoCo geom type -> its name
#: (mujoco 2.3 has no ``mjGEOM_SDF``; it is left out there, as that MuJoCo cannot load one either)
GEOM_TYPE_NAMES = {int(getattr(mujoco.mjtGeom, f"mjGEOM_{t.upper()}")): t for t in
                   ("plane", "hfield", "sphere", "capsule", "ellipsoid", "cylinder", "box", "mesh", "sdf")
                   if hasattr(mujoco.mjtGeom, f"mjGEOM_{t.upper()}")}


def mj_name(model, obj, i) -> str | None:
    """The name of MuJoCo object ``i`` of type ``obj`` (``mjtObj``), or None if it has none."""
    return mujoco.mj_id2name(model, obj, int(i))


def _parse_xml(xml_string: str):
    if not isinstance(xml_string, str):
        raise MirrorgenError(f"model XML must be a str, got {type(xml_string).__name__}", key="model_file")
    try:
        root = _DET.fromstring(xml_string)
    except Exception as exc:  # defusedxml raises ParseError or its own DefusedXmlException
        raise MirrorgenError(f"model XML does not parse ({exc})", key="model_file",
                             hint="expected the MJCF string robomimic stores as model_file") from None
    if root.tag != "mujoco":
        raise MirrorgenError(f"model XML root is <{root.tag}>, expected <mujoco>", key="model_file")
    return root


def kinematic_xml(xml_string: str) -> str:
    """The MJCF with every file reference removed, compilable on any machine.

    Mesh and height-field geoms become boxes of half-size 0.00123 m (placeholders: their
    symmetry is unknown), ``<mesh>``/``<hfield>``/``<skin>``/``<texture>`` assets are dropped and
    materials lose their texture. Bodies, joints, primitive geoms, sites keep their values,
    so kinematics are unchanged. ``<size>`` loses its contact and stack allocations
    (robosuite asks for ``njmax=nconmax=5000``, a 1.3 GB arena per ``MjData`` under MuJoCo 3):
    forward kinematics needs none of it.
    """
    root = _parse_xml(xml_string)
    for el in root.iter("size"):
        for a in ("njmax", "nconmax", "nstack", "memory"):
            el.attrib.pop(a, None)
    if root.find(".//include") is not None:
        raise MirrorgenError("model XML contains <include>, which cannot be resolved here",
                             key="model_file", hint="pass the fully expanded XML (env.sim.model.get_xml())")
    for parent in root.iter():
        for child in list(parent):
            if parent.tag == "asset" and child.tag in ("mesh", "hfield", "skin", "texture"):
                parent.remove(child)
            elif parent.tag == "deformable" and child.tag == "skin":
                parent.remove(child)
            elif child.tag == "material":
                child.attrib.pop("texture", None)
    if _MUJOCO_MAJOR < 3:
        _to_mujoco2(root)
    size = f"{PLACEHOLDER} {PLACEHOLDER} {PLACEHOLDER}"
    k = 0
    for geom in root.iter("geom"):
        if (geom.get("type") in ("mesh", "hfield", "sdf") or "mesh" in geom.attrib
                or "hfield" in geom.attrib):
            mesh = geom.attrib.pop("mesh", None)
            geom.attrib.pop("hfield", None)
            for a in ("fromto", "fitscale"):
                geom.attrib.pop(a, None)
            geom.set("type", "box")
            geom.set("size", size)
            if mesh is not None and geom.get("name") is None and not _in_default(root, geom):
                geom.set("name", f"__mirrorgen_mesh{k}__{mesh}")
                k += 1
    for el in root.iter():
        for a in _FILE_ATTRS:
            if a in el.attrib:
                raise MirrorgenError(f"<{el.tag}> references a file ({el.get(a)!r}), which the "
                                     "kinematic model cannot use", key="model_file",
                                     hint="only mesh, hfield, skin and texture files are supported")
    return _ET.tostring(root, encoding="unicode")


def _to_mujoco2(root) -> None:
    """A model saved by MuJoCo 3 (``mj_saveLastXML`` writes ``<light type="directional">``)
    read by MuJoCo 2.3, which knows only ``directional="true"``: lights do not move any body,
    so this changes nothing the kinematic model is used for. A joint with a ``range`` and no
    ``limited`` is limited in MuJoCo 3 (``autolimits`` defaults to true); 2.3 refuses it unless
    told so."""
    compiler = root.find("compiler")
    if compiler is None:
        compiler = _ET.SubElement(root, "compiler")
        root.remove(compiler)
        root.insert(0, compiler)
    compiler.attrib.setdefault("autolimits", "true")  # MuJoCo 3's default; 2.3 defaulted to false
    for light in root.iter("light"):
        kind = light.attrib.pop("type", None)
        if kind == "directional":
            light.set("directional", "true")


def _in_default(root, element) -> bool:
    for d in root.iter("default"):
        for g in d.iter("geom"):
            if g is element:
                return True
    return False


def kinematic_model(xml_string: str) -> mujoco.MjModel:
    """Compile :func:`kinematic_xml` of ``xml_string`` with MuJoCo."""
    text = kinematic_xml(xml_string)
    try:
        return mujoco.MjModel.from_xml_string(text)
    except Exception as exc:
        raise MirrorgenError(f"MuJoCo cannot compile the model XML without its assets ({exc})",
                             key="model_file") from None


def mesh_names_by_geom(xml_string: str) -> dict[str, str]:
    """geom name -> mesh name for the named mesh geoms of the original XML."""
    root = _parse_xml(xml_string)
    out = {}
    world = root.find("worldbody")
    if world is None:
        return out
    for g in world.iter("geom"):
        if "mesh" in g.attrib and g.get("name"):
            out[g.get("name")] = g.get("mesh")
    return out


def robot_name_from_meshes(xml_string: str, robot_prefix: str) -> str | None:
    """robosuite's robot model (``Panda``, ...) from the mesh paths of the robot's meshes."""
    root = _parse_xml(xml_string)
    found = set()
    for mesh in root.iter("mesh"):
        name, file = mesh.get("name") or "", mesh.get("file") or ""
        if not name.startswith(robot_prefix):
            continue
        mt = _ROBOT_DIR_RE.search(file)
        if mt:
            found.add(_ROBOT_MESH_DIRS.get(mt.group(1).lower(), mt.group(1)))
    if len(found) == 1:
        return found.pop()
    return None
