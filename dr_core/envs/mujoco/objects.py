"""Scene primitives: blocks, cups, a plate, a bin, a drawer cabinet, a box with a hinged lid,
latching buttons, coloured targets and a tap, as MJCF body snippets.

Each primitive is one root body named after the object, placed at the origin; the env moves it
at reset (free bodies through their free joint, fixed ones through ``model.body_pos``).
Articulated parts are child bodies with a named slide or hinge joint. Geometry constants are
module-level so tasks and experts can reason about heights.
"""

from __future__ import annotations

from dataclasses import dataclass, field

COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.12),
    "green": (0.15, 0.7, 0.2),
    "blue": (0.15, 0.3, 0.85),
    "yellow": (0.9, 0.8, 0.15),
}

BLOCK_HALF = 0.02  # 4 cm cubes
CUP_RADIUS, CUP_HEIGHT = 0.025, 0.08
PLATE_RADIUS, PLATE_HEIGHT = 0.07, 0.012
BIN_HALF, BIN_WALL_HEIGHT = 0.08, 0.07
TARGET_HALF = 0.04
BUTTON_TOP, BUTTON_TRAVEL = 0.03, 0.012
TAP_BAR_BOTTOM, TAP_BAR_TOP = 0.10, 0.13
# Drawer cabinet: the drawer slides out along -x (toward the robot) by up to DRAWER_TRAVEL.
CABINET_HALF_X, CABINET_HALF_Y, CABINET_HEIGHT = 0.09, 0.11, 0.09
DRAWER_TRAVEL = 0.16
DRAWER_FRONT_X = -0.1  # front panel centre, relative to the cabinet, drawer closed
DRAWER_PANEL_TOP = 0.10
HANDLE_TOP = 0.14
DRAWER_FLOOR_TOP = 0.015
# Box with a lid hinged at its back (+x) top edge; lid angle 0 = closed.
BOX_HALF, BOX_HEIGHT, LID_OPEN_ANGLE = 0.06, 0.06, 1.75


@dataclass(frozen=True, kw_only=True)
class ObjectSpec:
    """One scene object: its name, kind, MJCF body and how the env places it."""

    name: str
    kind: str  # block, cup, plate, bin, target, button, tap, drawer, cabinet, handle, box, lid
    xml: str = ""  # the root body ("" for parts that live inside another object's body)
    free: bool = False  # placed through a free joint (else through body_pos)
    graspable: bool = False
    excludes: tuple[tuple[str, str], ...] = field(default_factory=tuple)  # body pairs not colliding


def _rgba(color: str, alpha: float = 1.0) -> str:
    r, g, b = COLORS[color]
    return f"{r} {g} {b} {alpha}"


def block(color: str) -> ObjectSpec:
    name = f"{color}_block"
    h = BLOCK_HALF
    xml = (
        f'<body name="{name}"><freejoint name="{name}_free"/>'
        f'<geom name="{name}_geom" type="box" size="{h} {h} {h}" rgba="{_rgba(color)}" mass="0.05" '
        f'friction="0.5 0.01 0.001" condim="4"/></body>'
    )
    return ObjectSpec(name=name, kind="block", xml=xml, free=True, graspable=True)


def cup(color: str) -> ObjectSpec:
    name = f"{color}_cup"
    xml = (
        f'<body name="{name}"><freejoint name="{name}_free"/>'
        f'<geom name="{name}_geom" type="cylinder" size="{CUP_RADIUS} {CUP_HEIGHT / 2}" '
        f'rgba="{_rgba(color)}" mass="0.06" friction="0.5 0.01 0.001" condim="4"/></body>'
    )
    return ObjectSpec(name=name, kind="cup", xml=xml, free=True, graspable=True)


def plate() -> ObjectSpec:
    xml = (
        f'<body name="plate"><geom name="plate_geom" type="cylinder" '
        f'size="{PLATE_RADIUS} {PLATE_HEIGHT / 2}" pos="0 0 {PLATE_HEIGHT / 2}" rgba="0.92 0.92 '
        '0.88 1"/></body>'
    )
    return ObjectSpec(name="plate", kind="plate", xml=xml)


def _tray(name: str, h: float, wall_h: float, rgba: str, t: float = 0.005) -> str:
    """The geoms of an open square box of half-size ``h``: a floor and four walls."""
    walls = "".join(
        f'<geom name="{name}_wall{i}" type="box" size="{sx} {sy} {wall_h / 2}" pos="{px} {py} {wall_h / 2}" '
        f'rgba="{rgba}"/>'
        for i, (sx, sy, px, py) in enumerate(
            [(t, h, h - t, 0), (t, h, -h + t, 0), (h, t, 0, h - t), (h, t, 0, -h + t)]
        )
    )
    return f'<geom name="{name}_floor" type="box" size="{h} {h} 0.005" pos="0 0 0.005" rgba="{rgba}"/>{walls}'


def bin_() -> ObjectSpec:
    xml = f'<body name="bin">{_tray("bin", BIN_HALF, BIN_WALL_HEIGHT, "0.45 0.3 0.2 1")}</body>'
    return ObjectSpec(name="bin", kind="bin", xml=xml)


def target(color: str) -> ObjectSpec:
    name = f"{color}_target"
    xml = (
        f'<body name="{name}"><geom name="{name}_geom" type="box" size="{TARGET_HALF} {TARGET_HALF} 0.0008" '
        f'pos="0 0 0.0008" rgba="{_rgba(color, 0.9)}" contype="0" conaffinity="0"/></body>'
    )
    return ObjectSpec(name=name, kind="target", xml=xml)


def button(color: str) -> ObjectSpec:
    """A push button: the cap slides down under a press and springs back up (the task latches
    presses in its variables)."""
    name = f"{color}_button"
    xml = (
        f'<body name="{name}_base"><geom name="{name}_base_geom" type="cylinder" size="0.032 0.006" '
        f'pos="0 0 0.006" rgba="0.25 0.25 0.25 1"/>'
        f'<body name="{name}" pos="0 0 {BUTTON_TOP - 0.005}">'
        f'<joint name="{name}_joint" type="slide" axis="0 0 1" range="-{BUTTON_TRAVEL} 0" '
        f'damping="0.5" stiffness="40" springref="0.01" limited="true"/>'
        f'<geom name="{name}_geom" type="cylinder" size="0.022 0.005" rgba="{_rgba(color)}" mass="0.02"/>'
        f"</body></body>"
    )
    return ObjectSpec(name=name, kind="button", xml=xml, excludes=((f"{name}_base", name),))


def tap() -> ObjectSpec:
    """A tap: a fixed stem and a handle bar on a vertical hinge (turned by a grasp + yaw)."""
    bar_h = (TAP_BAR_TOP - TAP_BAR_BOTTOM) / 2
    xml = (
        f'<body name="tap_stem"><geom name="tap_foot" type="cylinder" size="0.03 0.005" pos="0 0 0.005" '
        f'rgba="0.6 0.6 0.65 1"/><geom name="tap_post" type="cylinder" size="0.007 {TAP_BAR_BOTTOM / 2}" '
        f'pos="0 0 {TAP_BAR_BOTTOM / 2}" rgba="0.6 0.6 0.65 1"/>'
        f'<body name="tap" pos="0 0 {TAP_BAR_BOTTOM}">'
        f'<joint name="tap_joint" type="hinge" axis="0 0 1" range="-2.2 2.2" damping="0.3" '
        f'frictionloss="0.05" limited="true"/>'
        f'<geom name="tap_geom" type="box" size="0.045 0.011 {bar_h}" pos="0 0 {bar_h}" '
        f'rgba="0.2 0.45 0.8 1" mass="0.05"/></body></body>'
    )
    return ObjectSpec(name="tap", kind="tap", xml=xml, graspable=True, excludes=(("tap_stem", "tap"),))


def cabinet() -> list[ObjectSpec]:
    """A cabinet with a drawer (slide joint ``drawer_joint``, 0 = closed) and a knob on top of
    the drawer's front panel."""
    hx, hy, h, t = CABINET_HALF_X, CABINET_HALF_Y, CABINET_HEIGHT, 0.006
    c = "0.55 0.45 0.35 1"
    d = "0.75 0.62 0.45 1"
    inner_hx, inner_hy = hx - 0.012, hy - 0.016
    panel_x = DRAWER_FRONT_X
    xml = (
        f'<body name="cabinet">'
        f'<geom name="cabinet_top" type="box" size="{hx} {hy} {t}" pos="0 0 {h - t}" rgba="{c}"/>'
        f'<geom name="cabinet_left" type="box" size="{hx} {t} {h / 2}" pos="0 {hy - t} {h / 2}" rgba="{c}"/>'
        f'<geom name="cabinet_right" type="box" size="{hx} {t} {h / 2}" pos="0 {-hy + t} {h / 2}" '
        f'rgba="{c}"/>'
        f'<geom name="cabinet_back" type="box" size="{t} {hy} {h / 2}" pos="{hx - t} 0 {h / 2}" rgba="{c}"/>'
        f'<body name="drawer" pos="0 0 0">'
        f'<joint name="drawer_joint" type="slide" axis="-1 0 0" range="0 {DRAWER_TRAVEL}" damping="8" '
        f'frictionloss="1.0" limited="true"/>'
        f'<geom name="drawer_floor" type="box" size="{inner_hx} {inner_hy} 0.005" pos="0 0 '
        f'{DRAWER_FLOOR_TOP - 0.005}" '
        f'rgba="{d}" mass="0.3"/>'
        f'<geom name="drawer_left" type="box" size="{inner_hx} 0.004 0.03" pos="0 '
        f'{inner_hy - 0.004} 0.04" rgba="{d}" mass="0.05"/>'
        f'<geom name="drawer_right" type="box" size="{inner_hx} 0.004 0.03" pos="0 '
        f'{-inner_hy + 0.004} 0.04" rgba="{d}" mass="0.05"/>'
        f'<geom name="drawer_rear" type="box" size="0.004 {inner_hy} 0.03" pos="{inner_hx - 0.004} '
        f'0 0.04" rgba="{d}" mass="0.05"/>'
        f'<geom name="drawer_panel" type="box" size="0.008 {hy} {DRAWER_PANEL_TOP / 2 - 0.003}" '
        f'pos="{panel_x} 0 {DRAWER_PANEL_TOP / 2 + 0.003}" rgba="{d}" mass="0.1"/>'
        f'<body name="drawer_handle" pos="{panel_x} 0 {DRAWER_PANEL_TOP}">'
        f'<geom name="drawer_handle_geom" type="box" size="0.01 0.01 {(HANDLE_TOP - DRAWER_PANEL_TOP) / 2}" '
        f'pos="0 0 {(HANDLE_TOP - DRAWER_PANEL_TOP) / 2}" rgba="0.3 0.3 0.3 1" mass="0.02"/></body>'
        f"</body></body>"
    )
    return [
        ObjectSpec(
            name="cabinet",
            kind="cabinet",
            xml=xml,
            excludes=(("cabinet", "drawer"), ("cabinet", "drawer_handle"), ("drawer", "drawer_handle")),
        ),
        ObjectSpec(name="drawer", kind="drawer"),
        ObjectSpec(name="drawer_handle", kind="handle", graspable=True),
    ]


def box_with_lid() -> list[ObjectSpec]:
    """An open box with a lid on a hinge along y at its back top edge (``lid_joint``, 0 = shut)."""
    h, H = BOX_HALF, BOX_HEIGHT
    xml = (
        f'<body name="box">{_tray("box", h, H, "0.3 0.55 0.6 1")}'
        f'<body name="box_lid" pos="{h} 0 {H}">'
        f'<joint name="lid_joint" type="hinge" axis="0 1 0" range="0 {LID_OPEN_ANGLE}" damping="0.002" '
        f'limited="true" armature="0.002"/>'
        f'<geom name="box_lid_geom" type="box" size="{h + 0.004} {h + 0.004} 0.005" pos="{-h} 0 0.005" '
        f'rgba="0.2 0.4 0.45 1" mass="0.08"/></body></body>'
    )
    return [
        ObjectSpec(name="box", kind="box", xml=xml, excludes=(("box", "box_lid"),)),
        ObjectSpec(name="box_lid", kind="lid"),
    ]
