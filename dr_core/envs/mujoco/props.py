"""Generic scene primitives for the AGNOSTOS task set, built from boxes, cylinders and spheres.

Each function returns :class:`~dr_core.envs.mujoco.objects.ObjectSpec` records like those of
:mod:`dr_core.envs.mujoco.objects`: one root body per object, free bodies with a
``<name>_free`` joint, fixed ones placed through ``model.body_pos``. One hinged-panel primitive
serves every door and lid (fridge, microwave, laptop, toilet seat, grill); one platform serves
every flat support (chopping board, phone base, shelf, grill, rack).
"""

from __future__ import annotations

from collections.abc import Sequence

from dr_core.envs.mujoco.objects import COLORS, ObjectSpec

Rgba = tuple[float, float, float, float]

PALETTE: dict[str, Rgba] = {
    **{k: (*v, 1.0) for k, v in COLORS.items()},
    "white": (0.93, 0.93, 0.9, 1.0),
    "grey": (0.55, 0.55, 0.58, 1.0),
    "dark": (0.2, 0.2, 0.22, 1.0),
    "wood": (0.62, 0.45, 0.28, 1.0),
    "brown": (0.45, 0.3, 0.2, 1.0),
    "orange": (0.95, 0.5, 0.1, 1.0),
    "pink": (0.9, 0.55, 0.6, 1.0),
    "silver": (0.75, 0.75, 0.78, 1.0),
    "cream": (0.95, 0.9, 0.75, 1.0),
    "purple": (0.55, 0.25, 0.7, 1.0),
    "bottle": (0.1, 0.35, 0.15, 1.0),
}


def rgba(colour: str | Rgba) -> str:
    c = PALETTE[colour] if isinstance(colour, str) else colour
    return " ".join(f"{v:.3g}" for v in c)


def box_geom(
    name: str, half: Sequence[float], pos: Sequence[float], colour: str | Rgba, extra: str = ""
) -> str:
    return (
        f'<geom name="{name}" type="box" size="{half[0]:.4g} {half[1]:.4g} {half[2]:.4g}" '
        f'pos="{pos[0]:.4g} {pos[1]:.4g} {pos[2]:.4g}" rgba="{rgba(colour)}" {extra}/>'
    )


def cyl_geom(
    name: str, r: float, hz: float, pos: Sequence[float], colour: str | Rgba, extra: str = ""
) -> str:
    return (
        f'<geom name="{name}" type="cylinder" size="{r:.4g} {hz:.4g}" '
        f'pos="{pos[0]:.4g} {pos[1]:.4g} {pos[2]:.4g}" rgba="{rgba(colour)}" {extra}/>'
    )


_GRIP = 'friction="0.9 0.01 0.001" condim="4"'


# -- free (movable) items ---------------------------------------------------------------------
def item(
    name: str,
    shape: str,
    size: Sequence[float],
    colour: str | Rgba,
    mass: float = 0.05,
    extra_geoms: str = "",
) -> ObjectSpec:
    """A graspable free body, origin at its centre: ``box`` (hx, hy, hz), ``cylinder`` (r, hz)
    or ``sphere`` (r,)."""
    s = " ".join(f"{v:.4g}" for v in size)
    xml = (
        f'<body name="{name}"><freejoint name="{name}_free"/>'
        f'<geom name="{name}_geom" type="{shape}" size="{s}" rgba="{rgba(colour)}" mass="{mass}" {_GRIP}/>'
        f"{extra_geoms}</body>"
    )
    return ObjectSpec(name=name, kind=name.rsplit("_", 1)[-1], xml=xml, free=True, graspable=True)


def square_ring(
    name: str, outer: float, bar: float, hz: float, colour: str | Rgba, mass: float = 0.06
) -> ObjectSpec:
    """A square frame (a ring or a roll): four bars around a square hole of half-size
    ``outer - 2 * bar``; origin at its centre."""
    o, b = outer, bar
    geoms = "".join(
        box_geom(f"{name}_bar{i}", half, pos, colour, f'mass="{mass / 4:.4g}" {_GRIP}')
        for i, (half, pos) in enumerate(
            [
                ((o, b, hz), (0, o - b, 0)),
                ((o, b, hz), (0, -o + b, 0)),
                ((b, o - 2 * b, hz), (o - b, 0, 0)),
                ((b, o - 2 * b, hz), (-o + b, 0, 0)),
            ]
        )
    )
    xml = f'<body name="{name}"><freejoint name="{name}_free"/>{geoms}</body>'
    return ObjectSpec(name=name, kind=name.rsplit("_", 1)[-1], xml=xml, free=True, graspable=True)


# -- fixed furniture --------------------------------------------------------------------------
def fixed(
    name: str, geoms: str, children: str = "", excludes: tuple[tuple[str, str], ...] = ()
) -> ObjectSpec:
    return ObjectSpec(
        name=name,
        kind=name.rsplit("_", 1)[-1],
        xml=f'<body name="{name}">{geoms}{children}</body>',
        excludes=excludes,
    )


def platform(name: str, hx: float, hy: float, height: float, colour: str | Rgba) -> ObjectSpec:
    """A solid block from the table to ``height`` (its top is the support surface)."""
    return fixed(name, box_geom(f"{name}_geom", (hx, hy, height / 2), (0, 0, height / 2), colour))


def open_box(
    name: str, hx: float, hy: float, wall_h: float, colour: str | Rgba, t: float = 0.005, base: float = 0.0
) -> ObjectSpec:
    """A container: floor and four walls (open top), standing on a plinth of height ``base``."""
    g = [box_geom(f"{name}_floor", (hx, hy, 0.005 + base / 2), (0, 0, 0.005 + base / 2), colour)]
    z = base + wall_h / 2
    for i, (half, pos) in enumerate(
        [
            ((t, hy, wall_h / 2), (hx - t, 0, z)),
            ((t, hy, wall_h / 2), (-hx + t, 0, z)),
            ((hx, t, wall_h / 2), (0, hy - t, z)),
            ((hx, t, wall_h / 2), (0, -hy + t, z)),
        ]
    ):
        g.append(box_geom(f"{name}_wall{i}", half, pos, colour))
    return fixed(name, "".join(g))


def post(
    name: str, half: float, height: float, colour: str | Rgba, foot: float = 0.03, foot_h: float = 0.008
) -> ObjectSpec:
    """A vertical square post on a thin foot (a peg, a stand)."""
    g = box_geom(f"{name}_foot", (foot, foot, foot_h / 2), (0, 0, foot_h / 2), "grey") + box_geom(
        f"{name}_geom", (half, half, height / 2), (0, 0, height / 2), colour
    )
    return fixed(name, g)


def shelf(
    name: str, hx: float, hy: float, height: float, colour: str | Rgba, back_h: float = 0.1
) -> ObjectSpec:
    """A raised shelf with a back panel and low side rails (a cupboard or bookshelf, open to
    the front and the top so a top-down gripper can reach it)."""
    t = 0.006
    g = (
        box_geom(f"{name}_top", (hx, hy, t), (0, 0, height - t), colour)
        + box_geom(f"{name}_leg0", (hx, t, (height - t) / 2), (0, hy - t, (height - t) / 2), colour)
        + box_geom(f"{name}_leg1", (hx, t, (height - t) / 2), (0, -hy + t, (height - t) / 2), colour)
        + box_geom(f"{name}_back", (t, hy, (height + back_h) / 2), (hx - t, 0, (height + back_h) / 2), colour)
    )
    return fixed(name, g)


def hinged(
    name: str,
    part: str,
    carcass: str,
    hinge_pos: Sequence[float],
    axis: Sequence[float],
    panel_half: Sequence[float],
    panel_offset: Sequence[float],
    open_max: float,
    colour: str | Rgba,
    damping: float = 0.05,
    frictionloss: float = 0.0,
    part_geoms: str = "",
    graspable_parts: Sequence[str] = (),
) -> list[ObjectSpec]:
    """A carcass ``name`` with a panel ``<name>_<part>`` on a hinge (joint ``<name>_<part>_joint``,
    0 = shut, up to ``open_max`` rad). The one door/lid primitive of the suite: a vertical axis
    makes a fridge or microwave door, a horizontal one a laptop lid, toilet seat or grill lid."""
    pname = f"{name}_{part}"
    panel = box_geom(f"{pname}_geom", panel_half, panel_offset, colour, 'mass="0.1"')
    xml = (
        f'<body name="{name}">{carcass}'
        f'<body name="{pname}" pos="{hinge_pos[0]:.4g} {hinge_pos[1]:.4g} {hinge_pos[2]:.4g}">'
        f'<joint name="{pname}_joint" type="hinge" axis="{axis[0]} {axis[1]} {axis[2]}" '
        f'range="0 {open_max:.4g}" '
        f'damping="{damping}" frictionloss="{frictionloss}" armature="0.002" limited="true"/>'
        f"{panel}{part_geoms}</body></body>"
    )
    specs = [
        ObjectSpec(name=name, kind=name.rsplit("_", 1)[-1], xml=xml, excludes=((name, pname),)),
        ObjectSpec(name=pname, kind=part),
    ]
    specs += [ObjectSpec(name=g, kind=g.rsplit("_", 1)[-1], graspable=True) for g in graspable_parts]
    return specs


def _jointed(
    base: str, base_geoms: str, name: str, pos: Sequence[float], joint: str, geoms: str
) -> ObjectSpec:
    """A fixed body ``base`` carrying a child body ``name`` on a joint ``<name>_joint`` (its
    type, axis and dynamics in ``joint``) at ``pos``; the two never collide with each other."""
    xml = (
        f'<body name="{base}">{base_geoms}'
        f'<body name="{name}" pos="{pos[0]:.4g} {pos[1]:.4g} {pos[2]:.4g}">'
        f'<joint name="{name}_joint" {joint}/>'
        f"{geoms}</body></body>"
    )
    return ObjectSpec(name=base, kind=base.rsplit("_", 1)[-1], xml=xml, excludes=((base, name),))


def knob(
    name: str,
    base: str,
    base_geoms: str,
    stem_top: float,
    bar_half: Sequence[float],
    colour: str | Rgba,
    xy: Sequence[float] = (0.0, 0.0),
) -> list[ObjectSpec]:
    """A turnable knob: a bar on a vertical hinge (``<name>_joint``) above ``stem_top``, on a
    fixed body ``base`` (an oven, a tap foot)."""
    bh = bar_half
    bar = box_geom(f"{name}_geom", bh, (0, 0, bh[2]), colour, f'mass="0.05" {_GRIP}')
    hinge = 'type="hinge" axis="0 0 1" range="-2.2 2.2" damping="0.3" frictionloss="0.05" limited="true"'
    return [
        _jointed(base, base_geoms, name, (xy[0], xy[1], stem_top), hinge, bar),
        ObjectSpec(name=name, kind="knob", graspable=True),
    ]


def push_button(
    name: str, base: str, base_geoms: str, pos: Sequence[float], colour: str | Rgba
) -> list[ObjectSpec]:
    """A spring-return push button ``name`` (slide joint ``<name>_joint``) at ``pos`` on a fixed
    body ``base`` (a lamp foot)."""
    cap = cyl_geom(f"{name}_geom", 0.02, 0.005, (0, 0, 0), colour, 'mass="0.02"')
    spring = (
        'type="slide" axis="0 0 1" range="-0.012 0" damping="0.5" stiffness="40" springref="0.01" '
        'limited="true"'
    )
    return [_jointed(base, base_geoms, name, pos, spring, cap), ObjectSpec(name=name, kind="button")]
