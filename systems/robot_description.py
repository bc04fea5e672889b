"""A robot description file as ``systems.robot`` reads it: where it is, its joints, its edited text.

- :func:`resolve_robot_path`: ``robot.path`` as a file: a plain path, or a ``package://`` /
  ``file://`` URI resolved by Drake's ``PackageMap`` (``package://example-robot-data/...`` resolves
  against the installed PyPI package ``example-robot-data``, the portable way for a scenario file
  to name one of its arms).
- :func:`model_joints`: the model's own ``<joint>`` elements by name. A URDF also has ``<joint
  name=...>`` elements inside ``<transmission>``, ``<ros2_control>`` or ``<gazebo>`` blocks (the
  Unitree Z1, the xArm7): those are references to a joint, not the joint, and carry no ``<limit>``.
- :func:`edited_description`: the text Drake parses (the named joints welded, the named links'
  inertia scaled for the true plant, ``<safety_controller>`` and mimics of welds dropped, collision
  elements dropped on request) and the effort limits [N m] the file gives per joint
  (URDF ``<limit effort>``, SDF ``<axis><limit><effort>``), whether or not it has ``<transmission>``.

Every refusal is a :class:`RobotLoadError` naming the field of ``systems.robot.RobotConfig``.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ElementTree
from pathlib import Path

__all__ = ["RobotLoadError", "resolve_robot_path", "model_joints", "edited_description", "ROBOTS_PACKAGE"]

ROBOTS_PACKAGE = "example-robot-data"
_URI_SCHEMES = ("package://", "file://")


class RobotLoadError(ValueError):
    """A robot description that cannot be used: missing file or package, unknown frame, floating
    base, wrong joint count. The message names the offending field."""


def package_map(robots_root: Path | None):
    """Drake's default ``PackageMap`` with ``example-robot-data`` at ``robots_root`` (when installed)."""
    from pydrake.multibody.parsing import PackageMap

    packages = PackageMap()
    if robots_root is not None and not packages.Contains(ROBOTS_PACKAGE):
        packages.Add(ROBOTS_PACKAGE, str(robots_root))
    return packages


def resolve_robot_path(path: str, robots_root: Path | None) -> Path:
    """``robot.path`` as an existing file: ``~`` expanded, a ``package://NAME/...`` or ``file://``
    URI resolved by Drake's ``PackageMap`` (with ``example-robot-data`` at ``robots_root``, None when
    it is not installed). A missing file or an unknown package is a :class:`RobotLoadError`."""
    if not str(path).startswith(_URI_SCHEMES):
        resolved = Path(path).expanduser()
    else:
        packages = package_map(robots_root)
        name = str(path)[len("package://"):].split("/", 1)[0] if str(path).startswith("package://") else None
        if name is not None and not packages.Contains(name):
            hint = (f"; {ROBOTS_PACKAGE} needs pip install -e \".[robots]\"" if name == ROBOTS_PACKAGE else "")
            raise RobotLoadError(f"robot.path: expected a package:// URI of a known package "
                                 f"({', '.join(sorted(packages.GetPackageNames()))}), got {path!r}{hint}")
        try:
            resolved = Path(packages.ResolveUrl(str(path)))
        except RuntimeError as error:              # a remote package offline, a malformed URI
            raise RobotLoadError(f"robot.path: cannot resolve {path!r}: {str(error).splitlines()[0]}") from None
    if not resolved.is_file():
        raise RobotLoadError(f"robot.path: expected an existing URDF or SDF file, got {str(resolved)!r} (no such file)")
    return resolved


def model_joints(root) -> dict:
    """The model's own ``<joint>`` elements by name: children of ``<robot>`` (URDF) or of a
    ``<model>`` (SDF), not the joint references of ``<transmission>``, ``<ros2_control>``, ``<gazebo>``."""
    owner = "model" if root.tag == "sdf" else "robot"
    parents = [root] if root.tag == owner else []
    parents += [element for element in root.iter(owner) if element is not root]
    return {joint.get("name"): joint for parent in parents for joint in parent.findall("joint")}


def _effort_limit(joint, is_sdf: bool) -> float | None:
    """The joint's effort limit [N m] (> 0 and finite), or None (no limit: absent, <= 0, inf; SDF's -1)."""
    if is_sdf:
        text = joint.findtext("axis/limit/effort")
    else:
        limit = joint.find("limit")
        text = None if limit is None else limit.get("effort")
    try:
        value = float(text) if text is not None else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) and value > 0 else None


def _scale_links(root, links: dict, scaled: tuple, mass_scale: float, inertia_scale: float, path: Path) -> None:
    is_sdf = root.tag == "sdf"
    for name in scaled:
        inertial = links[name].find("inertial") if name in links else None
        if inertial is None:
            with_inertia = sorted(n for n, link in links.items() if link.find("inertial") is not None)
            raise RobotLoadError(f"robot.scaled_links: expected links with <inertial> of {path.name} "
                                 f"({', '.join(with_inertia)}), got {name!r}")
        mass, inertia = inertial.find("mass"), inertial.find("inertia")
        if is_sdf:
            mass.text = repr(float(mass.text) * mass_scale)
            for element in inertia:
                element.text = repr(float(element.text) * inertia_scale)
        else:
            mass.set("value", repr(float(mass.get("value")) * mass_scale))
            for key, value in list(inertia.attrib.items()):
                inertia.set(key, repr(float(value) * inertia_scale))


def edited_description(path: Path, welded: tuple, scaled: tuple, mass_scale: float, inertia_scale: float,
                       drop_collisions: bool) -> tuple[str, dict]:
    """The URDF / SDF text with ``welded`` joints fixed and ``scaled`` links' inertia scaled; and the
    effort limits [N m] the file gives per (not welded) joint name."""
    root = ElementTree.parse(path).getroot()
    is_sdf = root.tag == "sdf"
    joints = model_joints(root)
    for name, joint in joints.items():
        if joint.get("type") == "floating":
            raise RobotLoadError(f"robot.path: expected a fixed-base arm, got {path.name} with a floating base "
                                 f"(joint {name!r} of type floating)")
    moving = sorted(name for name, joint in joints.items() if joint.get("type") not in ("fixed", None))
    for name in welded:
        if name not in moving:
            raise RobotLoadError(f"robot.welded_joints: expected moving joints of {path.name} ({', '.join(moving)}), "
                                 f"got {name!r}")
        joints[name].set("type", "fixed")
    for joint in joints.values():             # tags Drake ignores with a warning, and mimics of welds
        for element in joint.findall("safety_controller"):
            joint.remove(element)
        mimic = joint.find("mimic")
        if mimic is not None and (joint.get("name") in welded or mimic.get("joint") in welded):
            joint.remove(mimic)
    links = {link.get("name"): link for link in root.iter("link")}
    _scale_links(root, links, scaled, mass_scale, inertia_scale, path)
    if drop_collisions:
        for parent in root.iter("link"):
            for collision in parent.findall("collision"):
                parent.remove(collision)
    efforts = {name: limit for name, joint in joints.items()
               if name not in welded and (limit := _effort_limit(joint, is_sdf)) is not None}
    return ElementTree.tostring(root, encoding="unicode"), efforts
