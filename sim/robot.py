"""The robot shared by every task: a Cartesian gantry with a two-finger gripper and a wrist camera.

Kinematics (all slide joints, metres): `gantry_x` moves the bridge across the table,
`gantry_y` moves the carriage along the bridge (depth), `gantry_z` is the fingertip height above the
table top, and `finger_left`/`finger_right` are each finger's offset from the centre line (the
right one is coupled to the left by an equality, so one actuator drives both).

The action is the vector of position-actuator targets, `(4,) float64`:
`[x, y, z, finger]` in metres, applied at 50 Hz. Proprio is the joint positions, `(5,)`.

Grasping is physical contact plus a weld "assist" (see `Grasper`): holding free bodies by
friction alone with position-controlled fingers is fragile at a 2 ms step, so when the fingers
close around an object's grasp point the object is welded to the hand until they open again.
A grasp aimed off the grasp point finds nothing to weld and misses, as a real one would.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

JOINT_NAMES = ("gantry_x", "gantry_y", "gantry_z", "finger_left", "finger_right")
ACTION_NAMES = ("gantry_x", "gantry_y", "gantry_z", "gripper")

#: Finger offset from the centre line, m: fully open and fully closed.
FINGER_OPEN = 0.035
FINGER_CLOSED = 0.0
#: Commanded finger offsets below this count as "closing" for the grasp assist.
GRIP_CLOSING = 0.02
#: Joint limits of the gantry, m (fingertip height for z).
X_RANGE = (-0.45, 0.45)
Y_RANGE = (-0.38, 0.30)
Z_RANGE = (0.0, 0.55)
#: Height of the bridge above the table top, m.
BRIDGE_Z = 0.75
#: Where the hand starts: centred, above the front half of the table, gripper open.
HOME = np.array([0.0, -0.15, 0.30, FINGER_OPEN])


def robot_assets() -> str:
    """MJCF `<asset>` children used by the robot."""
    return """
    <material name="frame" rgba="0.25 0.27 0.30 1" specular="0.3"/>
    <material name="rail" rgba="0.65 0.67 0.70 1" specular="0.6" shininess="0.6"/>
    <material name="carriage" rgba="0.95 0.55 0.10 1" specular="0.4"/>
    <material name="finger" rgba="0.15 0.15 0.17 1" specular="0.2"/>
    <material name="pad" rgba="0.85 0.30 0.10 1"/>
    """


def robot_body() -> str:
    """MJCF worldbody children: the gantry frame, the moving bridge, carriage, hand and camera."""
    bz = BRIDGE_Z
    posts = "".join(
        f'<geom type="box" size="0.025 0.025 {bz / 2 + 0.03:.3f}" pos="{sx * 0.6} {sy * 0.42} '
        f'{bz / 2 - 0.03:.3f}" material="frame" contype="0" conaffinity="0"/>'
        for sx in (-1, 1)
        for sy in (-1, 1)
    )
    rails = "".join(
        f'<geom type="box" size="0.62 0.02 0.02" pos="0 {sy * 0.42} {bz + 0.02}" material="rail"'
        ' contype="0" conaffinity="0"/>'
        for sy in (-1, 1)
    )
    return f"""
    <body name="gantry_frame">
      {posts}{rails}
    </body>
    <body name="bridge" pos="0 0 {bz + 0.06}" gravcomp="1">
      <joint name="gantry_x" type="slide" axis="1 0 0" range="{X_RANGE[0]} {X_RANGE[1]}"
             damping="40" armature="1"/>
      <geom type="box" size="0.03 0.45 0.025" material="frame" mass="2" contype="0"
            conaffinity="0"/>
      <body name="carriage" gravcomp="1">
        <joint name="gantry_y" type="slide" axis="0 1 0" range="{Y_RANGE[0]} {Y_RANGE[1]}"
               damping="40" armature="1"/>
        <geom type="box" size="0.045 0.05 0.045" material="carriage" mass="1" contype="0"
              conaffinity="0"/>
        <body name="hand" pos="0 0 {-bz - 0.06}" gravcomp="1">
          <joint name="gantry_z" type="slide" axis="0 0 1" range="{Z_RANGE[0]} {Z_RANGE[1]}"
                 damping="40" armature="1"/>
          <geom type="cylinder" size="0.014 0.36" pos="0 0 0.46" material="rail" mass="0.5"
                contype="0" conaffinity="0"/>
          <geom type="box" size="0.045 0.01 0.016" pos="0 0 0.085" material="carriage"
                mass="0.3"/>
          <geom type="cylinder" size="0.02 0.01" pos="0 0 0.11" material="frame" mass="0.1"
                contype="0" conaffinity="0"/>
          <site name="pinch" pos="0 0 0.012" size="0.004" rgba="1 0 0 0"/>
          <camera name="wrist" pos="0 -0.075 0.068" xyaxes="1 0 0 0 0.707 0.707" fovy="80"/>
          <geom type="box" size="0.012 0.01 0.008" pos="0 -0.077 0.08" material="frame"
                contype="0" conaffinity="0"/>
          <geom type="box" size="0.005 0.034 0.004" pos="0 -0.043 0.085" material="frame"
                contype="0" conaffinity="0"/>
          <body name="finger_left" pos="0 0 0.036">
            <joint name="finger_left" type="slide" axis="1 0 0" range="0 {FINGER_OPEN}"
                   damping="2"/>
            <geom name="finger_left" type="box" size="0.006 0.009 0.034" pos="0.007 0 0"
                  material="finger" mass="0.05" friction="1.5 0.02 0.001"/>
            <geom type="box" size="0.002 0.0095 0.02" pos="0.0005 0 -0.012" material="pad"
                  contype="0" conaffinity="0"/>
          </body>
          <body name="finger_right" pos="0 0 0.036">
            <joint name="finger_right" type="slide" axis="-1 0 0" range="0 {FINGER_OPEN}"
                   damping="2"/>
            <geom name="finger_right" type="box" size="0.006 0.009 0.034" pos="-0.007 0 0"
                  material="finger" mass="0.05" friction="1.5 0.02 0.001"/>
            <geom type="box" size="0.002 0.0095 0.02" pos="-0.0005 0 -0.012" material="pad"
                  contype="0" conaffinity="0"/>
          </body>
        </body>
      </body>
    </body>
    """


def robot_actuators() -> str:
    """MJCF `<actuator>` and `<equality>` blocks; actuator order matches `ACTION_NAMES`."""
    return f"""
    <equality>
      <joint joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0"/>
    </equality>
    <actuator>
      <position name="gantry_x" joint="gantry_x" kp="3000" kv="250"
                ctrlrange="{X_RANGE[0]} {X_RANGE[1]}"/>
      <position name="gantry_y" joint="gantry_y" kp="3000" kv="250"
                ctrlrange="{Y_RANGE[0]} {Y_RANGE[1]}"/>
      <position name="gantry_z" joint="gantry_z" kp="3000" kv="250"
                ctrlrange="{Z_RANGE[0]} {Z_RANGE[1]}"/>
      <position name="gripper" joint="finger_left" kp="300" kv="8"
                ctrlrange="{FINGER_CLOSED} {FINGER_OPEN}"/>
    </actuator>
    """


def clip_action(action: np.ndarray) -> np.ndarray:
    """The action clipped to the actuators' control ranges, `(4,) float64`."""
    lo = np.array([X_RANGE[0], Y_RANGE[0], Z_RANGE[0], FINGER_CLOSED])
    hi = np.array([X_RANGE[1], Y_RANGE[1], Z_RANGE[1], FINGER_OPEN])
    return np.clip(np.asarray(action, dtype=np.float64).reshape(4), lo, hi)


@dataclass
class Grasper:
    """Weld-assisted grasping of the bodies named in `bodies`.

    The model must hold one inactive `<weld body1="hand" body2=NAME>` per body (see
    `grasp_welds`). Each control step `update()` welds the body whose grasp point is within
    `tolerance` of the pinch point when the fingers are commanded closed, and releases it when
    they open. `held` is the index into `bodies` of the held body, or None.
    """

    bodies: tuple[str, ...]
    tolerance: float = 0.018
    held: int | None = None

    def bind(self, model: mujoco.MjModel) -> None:
        self._bids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in self.bodies]
        self._eqs = [
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, f"grasp_{b}")
            for b in self.bodies
        ]
        self._hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self._pinch = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "pinch")
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "finger_left")
        self._finger = int(model.jnt_qposadr[jid])
        self._model = model
        self.held = None

    def update(self, data: mujoco.MjData, finger_cmd: float, allowed: list[bool]) -> None:
        """Weld or release given the commanded finger offset; `allowed[i]` False skips body i."""
        closing = finger_cmd < GRIP_CLOSING
        if self.held is not None and not closing:
            data.eq_active[self._eqs[self.held]] = 0
            self.held = None
        if self.held is None and closing and data.qpos[self._finger] < GRIP_CLOSING:
            pinch = data.site_xpos[self._pinch]
            for i, bid in enumerate(self._bids):
                if allowed[i] and np.linalg.norm(data.xpos[bid] - pinch) < self.tolerance:
                    self._weld(data, i)
                    break

    def _weld(self, data: mujoco.MjData, i: int) -> None:
        # The weld keeps the current relative pose of the body in the hand frame.
        m, eq, bid = self._model, self._eqs[i], self._bids[i]
        hq, bq = data.xquat[self._hand], data.xquat[bid]
        hinv = np.zeros(4)
        mujoco.mju_negQuat(hinv, hq)
        rel_pos = np.zeros(3)
        mujoco.mju_rotVecQuat(rel_pos, data.xpos[bid] - data.xpos[self._hand], hinv)
        rel_quat = np.zeros(4)
        mujoco.mju_mulQuat(rel_quat, hinv, bq)
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:6] = rel_pos
        m.eq_data[eq, 6:10] = rel_quat
        m.eq_data[eq, 10] = 1.0
        data.eq_active[eq] = 1
        self.held = i

    def release_all(self, data: mujoco.MjData) -> None:
        for eq in self._eqs:
            data.eq_active[eq] = 0
        self.held = None


def grasp_welds(bodies: tuple[str, ...]) -> str:
    """MJCF `<equality>` block with one inactive weld per graspable body."""
    welds = "".join(
        f'<weld name="grasp_{b}" body1="hand" body2="{b}" active="false" '
        f'solref="0.01 1" solimp="0.95 0.99 0.001"/>'
        for b in bodies
    )
    return f"<equality>{welds}</equality>"
