"""Robot view: a URDF (`--urdf`) posed from the episode's joint states, in the 3D scene.

A small URDF reader (links with box, cylinder and sphere visuals; revolute, continuous,
prismatic and fixed joints) and forward kinematics in numpy. Mesh visuals are not loaded
(the app opens no file but the URDF it was given); their links show as coordinate frames.
Lengths in metres, angles in radians, poses as (4, 4) float64 homogeneous transforms.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import viser
import viser.transforms as vtf

from data_schemas.episode import JOINT_STATE, Episode
from data_schemas.errors import BppError, EpisodeError

JointType = Literal["revolute", "continuous", "prismatic", "fixed"]
JOINT_TYPES: tuple[JointType, ...] = ("revolute", "continuous", "prismatic", "fixed")
Shape = Literal["box", "cylinder", "sphere", "mesh"]


class UrdfError(BppError):
    """The URDF given with --urdf cannot be used."""


@dataclass(frozen=True)
class Visual:
    """One visual of a link. `size`: box (x, y, z); cylinder (radius, length); sphere (r,)."""

    shape: Shape
    size: tuple[float, ...]
    origin: np.ndarray
    rgb: tuple[int, int, int] = (180, 180, 190)


@dataclass(frozen=True)
class Joint:
    name: str
    type: JointType
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray


@dataclass(frozen=True)
class Robot:
    """A parsed URDF: links (name -> visuals), joints in parent-before-child order."""

    name: str
    root: str
    links: dict[str, tuple[Visual, ...]]
    joints: tuple[Joint, ...]


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed X, then Y, then Z) as a (3, 3) rotation."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by `angle` about unit `axis` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _floats(text: str | None, n: int, default: tuple[float, ...], where: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=np.float64)
    try:
        vals = [float(x) for x in text.split()]
    except ValueError:
        vals = []
    if len(vals) != n or not all(np.isfinite(vals)):
        raise UrdfError(f"{where}: expected {n} numbers, got {text!r}; fix the URDF")
    return np.array(vals, dtype=np.float64)


def _origin(el: ET.Element | None, where: str) -> np.ndarray:
    t = np.eye(4)
    if el is not None:
        t[:3, :3] = rpy_matrix(_floats(el.get("rpy"), 3, (0, 0, 0), where))
        t[:3, 3] = _floats(el.get("xyz"), 3, (0, 0, 0), where)
    return t


def _visual(el: ET.Element, where: str) -> Visual | None:
    geom = el.find("geometry")
    if geom is None or len(geom) == 0:
        return None
    g = geom[0]
    origin = _origin(el.find("origin"), where)
    rgb = (180, 180, 190)
    color = el.find("material/color")
    if color is not None:
        rgba = _floats(color.get("rgba"), 4, (0.7, 0.7, 0.75, 1), where)
        rgb = (int(rgba[0] * 255), int(rgba[1] * 255), int(rgba[2] * 255))
    if g.tag == "box":
        return Visual("box", tuple(_floats(g.get("size"), 3, (0.1,) * 3, where)), origin, rgb)
    if g.tag == "cylinder":
        size = (
            float(_floats(g.get("radius"), 1, (0.05,), where)[0]),
            float(_floats(g.get("length"), 1, (0.1,), where)[0]),
        )
        return Visual("cylinder", size, origin, rgb)
    if g.tag == "sphere":
        return Visual(
            "sphere", (float(_floats(g.get("radius"), 1, (0.05,), where)[0]),), origin, rgb
        )
    return Visual("mesh", (), origin, rgb)


def parse_urdf(path: Path) -> Robot:
    """Read a URDF file. Raises `UrdfError` with a one-line message."""
    try:
        root = ET.fromstring(path.read_bytes())
    except (OSError, ET.ParseError) as e:
        raise UrdfError(f"{path}: cannot read the URDF ({e}); fix --urdf") from None
    if root.tag != "robot":
        raise UrdfError(f"{path}: not a URDF (top element <{root.tag}>); fix --urdf")
    links: dict[str, tuple[Visual, ...]] = {}
    for link in root.findall("link"):
        name = link.get("name", "")
        where = f"{path}: link {name}"
        vis = [v for el in link.findall("visual") if (v := _visual(el, where)) is not None]
        links[name] = tuple(vis)
    joints: list[Joint] = []
    for j in root.findall("joint"):
        where = f"{path}: joint {j.get('name')}"
        raw_type = j.get("type", "fixed")
        # floating/planar joints are shown at their origin
        jtype: JointType = raw_type if raw_type in JOINT_TYPES else "fixed"
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise UrdfError(f"{where}: needs <parent> and <child>; fix the URDF")
        axis_el = j.find("axis")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else None, 3, (1, 0, 0), where)
        norm = float(np.linalg.norm(axis))
        joints.append(
            Joint(
                j.get("name", ""),
                jtype,
                parent.get("link", ""),
                child.get("link", ""),
                _origin(j.find("origin"), where),
                axis / norm if norm > 0 else np.array([1.0, 0, 0]),
            )
        )
    children = {j.child for j in joints}
    roots = [n for n in links if n not in children]
    if len(roots) != 1:
        raise UrdfError(f"{path}: expected one root link, found {roots or 'none'}; fix the URDF")
    return Robot(root.get("name", "robot"), roots[0], links, _ordered(joints, roots[0], path))


def _ordered(joints: list[Joint], root: str, path: Path) -> tuple[Joint, ...]:
    by_parent: dict[str, list[Joint]] = {}
    for j in joints:
        by_parent.setdefault(j.parent, []).append(j)
    out: list[Joint] = []
    stack = [root]
    while stack:
        link = stack.pop()
        for j in by_parent.get(link, []):
            out.append(j)
            stack.append(j.child)
    if len(out) != len(joints):
        raise UrdfError(f"{path}: joints do not form one tree from {root}; fix the URDF")
    return tuple(out)


def forward_kinematics(robot: Robot, q: dict[str, float]) -> dict[str, np.ndarray]:
    """World pose (4, 4) of every link; joints missing from `q` are at 0."""
    poses = {robot.root: np.eye(4)}
    for j in robot.joints:
        motion = np.eye(4)
        v = q.get(j.name, 0.0)
        if j.type in ("revolute", "continuous"):
            motion[:3, :3] = axis_angle_matrix(j.axis, v)
        elif j.type == "prismatic":
            motion[:3, 3] = j.axis * v
        poses[j.child] = poses[j.parent] @ j.origin @ motion
    return poses


@dataclass(frozen=True)
class JointTrack:
    """Joint positions over time. `times_ns`: (N,) int64; `positions`: (N, J) float64."""

    topic: str
    names: tuple[str, ...]
    times_ns: np.ndarray
    positions: np.ndarray

    @staticmethod
    def from_episode(episode: Episode) -> JointTrack | None:
        """The measured joint states (a JointState topic named like joint_states, else the
        first non-action one); None when the episode has none."""
        cands = sorted(n for n, t in episode.topics.items() if t.msgtype == JOINT_STATE and t.count)
        preferred = [n for n in cands if "joint_states" in n] or [
            n for n in cands if "action" not in n
        ]
        if not preferred:
            return None
        topic = preferred[0]
        names: tuple[str, ...] = ()
        times, rows = [], []
        for t, msg in episode.reader.iter_topic(topic):
            if not names:
                names = tuple(str(n) for n in msg.name)
            pos = np.asarray(msg.position, dtype=np.float64)
            if len(pos) != len(names):
                raise EpisodeError(f"{episode.path}: {topic} changes its joint count at t={t}")
            times.append(t)
            rows.append(pos)
        if not names:
            return None
        return JointTrack(topic, names, np.asarray(times, np.int64), np.stack(rows))

    def at(self, t_ns: int) -> dict[str, float]:
        """Joint positions of the newest message at or before `t_ns` (the first before it)."""
        i = max(0, int(np.searchsorted(self.times_ns, t_ns, side="right")) - 1)
        return {n: float(v) for n, v in zip(self.names, self.positions[i], strict=True)}


class RobotView:
    """The robot's links in a viser scene, one frame per link, visuals as its children."""

    def __init__(self, scene: Any, robot: Robot, prefix: str = "/robot") -> None:
        self.robot = robot
        self.frames: dict[str, viser.FrameHandle] = {}
        for link, visuals in robot.links.items():
            has_mesh = any(v.shape == "mesh" for v in visuals) or not visuals
            frame = scene.add_frame(
                f"{prefix}/{link}", show_axes=has_mesh, axes_length=0.05, axes_radius=0.004
            )
            self.frames[link] = frame
            for i, v in enumerate(visuals):
                name = f"{prefix}/{link}/visual_{i}"
                pos = tuple(v.origin[:3, 3])
                wxyz = tuple(vtf.SO3.from_matrix(v.origin[:3, :3]).wxyz)
                if v.shape == "box":
                    scene.add_box(name, color=v.rgb, dimensions=v.size, position=pos, wxyz=wxyz)
                elif v.shape == "cylinder":
                    scene.add_cylinder(
                        name,
                        radius=v.size[0],
                        height=v.size[1],
                        color=v.rgb,
                        position=pos,
                        wxyz=wxyz,
                    )
                elif v.shape == "sphere":
                    scene.add_icosphere(name, radius=v.size[0], color=v.rgb, position=pos)
        self.pose({})

    def pose(self, q: dict[str, float]) -> None:
        """Place every link for joint positions `q` (name -> rad or m)."""
        for link, t in forward_kinematics(self.robot, q).items():
            frame = self.frames.get(link)
            if frame is not None:
                frame.position = tuple(t[:3, 3])
                frame.wxyz = tuple(vtf.SO3.from_matrix(t[:3, :3]).wxyz)
