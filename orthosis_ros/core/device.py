"""The orthosis's own mass and inertia, from the paper's part dimensions (paper §II, Fig. 1).

Parts (``config/device.yaml``), each on one segment of each leg or on the HAT, with its COM on
the segment's axis (the braces are coaxial with the limb; the uprights and the four-bar lie
beside it, so their sagittal projection is on the axis):

=====================  =======  ==================================================  =========
part                   segment  position of its COM (from the segment's origin)     shape
=====================  =======  ==================================================  =========
thigh holder           thigh    ``position_ratio * L_thigh`` from the knee          tube
shank holder           shank    ``position_ratio * L_shank`` from the ankle         tube
waist belt             HAT      ``position_above_hip`` from the hip                 elliptic band
thigh link (upright)   thigh    half its length from the knee                       flat bar
shank link (upright)   shank    half its length below the knee                      flat bar
knee and hip pins      thigh    at the knee (0) and the hip (``L_thigh``)           rod
four-bar AB = s        thigh    ``s / 2`` from the knee, along the thigh            flat bar
crank BC = p           thigh    lumped at B (``s`` from the knee)                   flat bar
coupler CD = q         both     half at B on the thigh, half at D on the shank      flat bar
shank link DA = l      shank    ``l / 2`` below the knee, along the shank           flat bar
pins at B, C, D        both     B, C on the thigh at B; D on the shank at ``l``     rod
crank gear             thigh    at B                                                disc
pinion, motor, gear-   thigh    one gear centre distance beyond B along the thigh   disc,
head                                                                                cylinders
=====================  =======  ==================================================  =========

Paper assumption 4 (thigh + thigh holder + thigh link = one link; the same for the shank) is
:func:`body_with_device`: each segment's mass, COM and inertia become those of the segment and
its parts together (:func:`.anthropometry.composite_on_axis`, the parallel-axis theorem).

Approximations, stated: the four-bar's mounting direction is not in the paper, so AB and DA are
taken along the thigh and shank axes; the crank and coupler move relative to both segments, so
the crank is lumped at B and the coupler split between its ends (C placed at B), which keeps
their mass exact and their first moment about the knee within ``p`` (25 mm on the paper's
design); their own rotational inertia about their COM, which does not turn with either segment,
is dropped (< 1e-3 kg m^2 on the paper's design). The motor's rotor inertia reflected through
the gears (181 g cm^2 times the square of the motor-to-knee ratio, about 16 kg m^2 at the knee
on the paper's design) is motor-side dynamics and not part of the body model.

Sagittal-plane inertias about each part's COM, axis z normal to the plane (mediolateral):

* tube of inner radius r1, outer r2 = r1 + t, height h along the segment axis (the holders),
  turning about a diameter: ``m = rho pi (r2^2 - r1^2) h``, ``I = m (3 (r1^2 + r2^2) + h^2) / 12``;
* elliptic band, inner semi-axes a (mediolateral, along z) and b (anteroposterior, in the
  plane), outer semi-axes a + t and b + t, height h along the HAT axis:
  ``m = rho h pi ((a + t)(b + t) - a b)``,
  ``I = rho h pi ((a + t)(b + t)^3 - a b^3) / 4 + m h^2 / 12``
  (the second moment of a filled ellipse about its a-axis is ``pi a b^3 / 4``);
* flat bar of length L and in-plane width w: ``I = m (L^2 + w^2) / 12``;
* pin (rod along z) of diameter d, disc (gear) and cylinder (motor, gearhead) of radius r, all
  turning about their own axis z: ``I = m r^2 / 2``.

References
----------
.. [1] Knee-orthosis paper, /work/shared/paper/knee-orthosis-paper.txt, §II (belt 170 x 120 mm,
   4 mm thick, 40 mm high; holders inner radii 108 and 68 mm, 100 mm high, 4 mm thick; thigh
   link 480 mm; 6 mm pins), §III-A assumption 4, §III-B (18-tooth pinion, 3:1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import fourbar as fb
from .anthropometry import composite_on_axis
from .body import BodyModel, SegmentParameters
from .config import load_config

__all__ = [
    "DEVICE_SEGMENTS",
    "NO_DEVICE",
    "is_no_device",
    "load_device_option",
    "dressed_body",
    "Part",
    "DeviceSpec",
    "tube_inertia",
    "elliptic_band_inertia",
    "bar_inertia",
    "axial_cylinder_inertia",
    "device_from_mapping",
    "load_device",
    "device_parts",
    "body_with_device",
    "design_mass_moments",
    "segment_moments",
]

#: Segments that carry device parts (each leg's thigh and shank, and the HAT).
DEVICE_SEGMENTS: tuple[str, ...] = ("thigh", "shank", "hat")
_MM = 1e-3


@dataclass(frozen=True)
class Part:
    """One rigid part: mass (kg), COM along its segment's axis from the origin (m), inertia
    about its own COM normal to the sagittal plane (kg m^2)."""

    name: str
    segment: str
    mass_kg: float
    position_m: float
    inertia_kg_m2: float


# --- closed forms (SI in, SI out) ---------------------------------------------------------------


def tube_inertia(density_kg_m3: float, inner_radius_m: float, thickness_m: float,
                 height_m: float) -> tuple[float, float]:
    """Mass (kg) and transverse COM inertia (kg m^2) of a hollow cylinder.

    ``m = rho pi (r2^2 - r1^2) h``, ``I = m (3 (r1^2 + r2^2) + h^2) / 12`` about a diameter
    through the COM, with ``r2 = r1 + t``.
    """
    r1, r2 = inner_radius_m, inner_radius_m + thickness_m
    m = density_kg_m3 * math.pi * (r2**2 - r1**2) * height_m
    return m, m * (3.0 * (r1**2 + r2**2) + height_m**2) / 12.0


def elliptic_band_inertia(density_kg_m3: float, semi_axis_z_m: float, semi_axis_x_m: float,
                          thickness_m: float, height_m: float) -> tuple[float, float]:
    """Mass (kg) and COM inertia about the z axis (kg m^2) of an elliptic band.

    The band lies between the ellipses of semi-axes (a, b) and (a + t, b + t), a along z, b
    along x, and is ``height_m`` tall along y: ``m = rho h pi ((a+t)(b+t) - a b)``,
    ``I_z = rho h pi ((a+t)(b+t)^3 - a b^3) / 4 + m h^2 / 12``.
    """
    a, b, t, h = semi_axis_z_m, semi_axis_x_m, thickness_m, height_m
    m = density_kg_m3 * h * math.pi * ((a + t) * (b + t) - a * b)
    second_x = density_kg_m3 * h * math.pi * ((a + t) * (b + t) ** 3 - a * b**3) / 4.0
    return m, second_x + m * h**2 / 12.0


def bar_inertia(density_kg_m3: float, length_m: NDArray | float, width_m: float,
                thickness_m: float) -> tuple[Any, Any]:
    """Mass (kg) and COM inertia (kg m^2) of a flat bar turning in the plane of its length and
    width: ``m = rho L w t``, ``I = m (L^2 + w^2) / 12``. Vectorised over ``length_m``."""
    m = density_kg_m3 * np.asarray(length_m, dtype=float) * width_m * thickness_m
    return m, m * (np.asarray(length_m, dtype=float) ** 2 + width_m**2) / 12.0


def axial_cylinder_inertia(mass_kg: float, radius_m: float) -> float:
    """COM inertia of a solid cylinder or disc about its own axis, ``m r^2 / 2`` (kg m^2)."""
    return 0.5 * mass_kg * radius_m**2


# --- the spec ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class DeviceSpec:
    """Validated device description (SI). See ``config/device.yaml`` for the meaning of each
    field; every length in m, density in kg/m^3, mass in kg."""

    density_kg_m3: float
    pin_density_kg_m3: float
    thigh_holder: tuple[float, float, float, float]  # inner radius, thickness, height, ratio
    shank_holder: tuple[float, float, float, float]
    belt: tuple[float, float, float, float, float]  # a (ML), b (AP), thickness, height, above hip
    thigh_link_length_m: float | None  # None: the thigh's own length
    shank_link_length_m: float | None
    link_width_m: float
    link_thickness_m: float
    pin_diameter_m: float
    pin_length_m: float
    gear_module_m: float
    gear_face_width_m: float
    motor_mass_kg: float
    motor_radius_m: float
    gearhead_mass_kg: float
    gearhead_radius_m: float
    material: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        for name in ("thigh_link_length_m", "shank_link_length_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"device.{name} must be positive and finite, got {v!r}")
        for name in ("density_kg_m3", "pin_density_kg_m3", "link_width_m", "link_thickness_m",
                     "pin_diameter_m", "pin_length_m", "gear_module_m", "gear_face_width_m",
                     "motor_radius_m", "gearhead_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"device.{name} must be positive and finite, got {v!r}")
        for name in ("motor_mass_kg", "gearhead_mass_kg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"device.{name} must be >= 0 and finite, got {v!r}")
        for name in ("thigh_holder", "shank_holder"):
            r, t, h, ratio = getattr(self, name)
            if min(r, t, h) <= 0.0 or not 0.0 <= ratio <= 1.0:
                raise ValueError(f"device.{name}: radius, thickness and height must be > 0 and "
                                 f"position_ratio in [0, 1], got {getattr(self, name)!r}")
        if min(self.belt[:4]) <= 0.0:
            raise ValueError(f"device.belt: semi-axes, thickness and height must be > 0, "
                             f"got {self.belt!r}")


def _mapping(where: str, data: Any, allowed: set[str]) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must be a mapping, got {type(data).__name__}")
    unknown = set(data) - allowed
    missing = allowed - set(data)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed {sorted(allowed)}")
    if missing:
        raise ValueError(f"{where}: missing key(s) {sorted(missing)}")
    return data


def _num(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number, got {value!r}")
    return float(value)


_TOP = {"source", "materials", "material", "pin_material", "holders", "belt", "links", "pins",
        "gears", "motor", "gearhead"}


def _link_length(kind: str, value: Any) -> float | None:
    if value == "segment":
        return None
    return _num(f"device.links.{kind}_length_mm (a number or 'segment')", value) * _MM


def device_from_mapping(data: Mapping[str, Any]) -> DeviceSpec:
    """Build a :class:`DeviceSpec` from the layout of ``config/device.yaml`` (mm, kg/m^3, kg)."""
    _mapping("device", data, _TOP)
    materials = data["materials"]
    if not isinstance(materials, Mapping) or not materials:
        raise ValueError("device.materials must map names to {density_kg_m3: ...}")
    dens: dict[str, float] = {}
    for name, spec in materials.items():
        _mapping(f"device.materials.{name}", spec, {"density_kg_m3"})
        dens[name] = _num(f"device.materials.{name}.density_kg_m3", spec["density_kg_m3"])
    for key in ("material", "pin_material"):
        if data[key] not in dens:
            raise ValueError(f"device.{key} {data[key]!r} is not one of device.materials "
                             f"{sorted(dens)}")
    hold = _mapping("device.holders", data["holders"], {"thigh", "shank"})
    holder_keys = {"inner_radius_mm", "thickness_mm", "height_mm", "position_ratio"}

    def holder(kind: str) -> tuple[float, float, float, float]:
        h = _mapping(f"device.holders.{kind}", hold[kind], holder_keys)
        w = f"device.holders.{kind}"
        return (_num(f"{w}.inner_radius_mm", h["inner_radius_mm"]) * _MM,
                _num(f"{w}.thickness_mm", h["thickness_mm"]) * _MM,
                _num(f"{w}.height_mm", h["height_mm"]) * _MM,
                _num(f"{w}.position_ratio", h["position_ratio"]))

    belt = _mapping("device.belt", data["belt"], {"semi_axis_mediolateral_mm",
                                                  "semi_axis_anteroposterior_mm",
                                                  "thickness_mm", "height_mm",
                                                  "position_above_hip_mm"})
    links = _mapping("device.links", data["links"], {"thigh_length_mm", "shank_length_mm",
                                                     "width_mm", "thickness_mm"})
    pins = _mapping("device.pins", data["pins"], {"diameter_mm", "length_mm"})
    gears = _mapping("device.gears", data["gears"], {"module_mm", "face_width_mm"})
    motor = _mapping("device.motor", data["motor"], {"name", "mass_kg", "diameter_mm",
                                                     "source"})
    head = _mapping("device.gearhead", data["gearhead"], {"name", "mass_kg", "diameter_mm",
                                                          "source"})
    b = {k: _num(f"device.belt.{k}", v) for k, v in belt.items()}
    return DeviceSpec(
        density_kg_m3=dens[data["material"]],
        pin_density_kg_m3=dens[data["pin_material"]],
        thigh_holder=holder("thigh"),
        shank_holder=holder("shank"),
        belt=(b["semi_axis_mediolateral_mm"] * _MM, b["semi_axis_anteroposterior_mm"] * _MM,
              b["thickness_mm"] * _MM, b["height_mm"] * _MM, b["position_above_hip_mm"] * _MM),
        thigh_link_length_m=_link_length("thigh", links["thigh_length_mm"]),
        shank_link_length_m=_link_length("shank", links["shank_length_mm"]),
        link_width_m=_num("device.links.width_mm", links["width_mm"]) * _MM,
        link_thickness_m=_num("device.links.thickness_mm", links["thickness_mm"]) * _MM,
        pin_diameter_m=_num("device.pins.diameter_mm", pins["diameter_mm"]) * _MM,
        pin_length_m=_num("device.pins.length_mm", pins["length_mm"]) * _MM,
        gear_module_m=_num("device.gears.module_mm", gears["module_mm"]) * _MM,
        gear_face_width_m=_num("device.gears.face_width_mm", gears["face_width_mm"]) * _MM,
        motor_mass_kg=_num("device.motor.mass_kg", motor["mass_kg"]),
        motor_radius_m=0.5 * _num("device.motor.diameter_mm", motor["diameter_mm"]) * _MM,
        gearhead_mass_kg=_num("device.gearhead.mass_kg", head["mass_kg"]),
        gearhead_radius_m=0.5 * _num("device.gearhead.diameter_mm", head["diameter_mm"]) * _MM,
        material=str(data["material"]),
        source=str(data.get("source", "")),
    )


def load_device(path: str | Path) -> DeviceSpec:
    """Load and validate a device YAML file (see ``config/device.yaml``)."""
    return load_config(path, "device", device_from_mapping)


#: The value of a node's ``device_file`` parameter that leaves the orthosis's mass out.
NO_DEVICE = "none"


def is_no_device(value: str | Path) -> bool:
    """Whether a ``device_file`` value (or a recorded device text) is :data:`NO_DEVICE`."""
    return str(value).strip().lower() == NO_DEVICE


def load_device_option(path: str | Path) -> DeviceSpec | None:
    """A node's ``device_file``: the device YAML, or None for :data:`NO_DEVICE` (the paper's
    model without the orthosis's own mass)."""
    if is_no_device(path):
        return None
    return load_device(path)


def dressed_body(body: BodyModel, spec: DeviceSpec | None,
                 mechanism: fb.FourBarDesign | None) -> BodyModel:
    """``body`` wearing the orthosis of ``spec`` with ``mechanism``'s four-bar, motor and
    gearhead (:func:`device_parts`, :func:`body_with_device`); ``body`` itself when ``spec``
    is None."""
    if spec is None:
        return body
    return body_with_device(body, device_parts(spec, body, mechanism))


# --- parts on the segments --------------------------------------------------------------------


def _pin(spec: DeviceSpec) -> tuple[float, float]:
    m = spec.pin_density_kg_m3 * math.pi * spec.pin_diameter_m**2 / 4.0 * spec.pin_length_m
    return m, axial_cylinder_inertia(m, spec.pin_diameter_m / 2.0)


def _gear(spec: DeviceSpec, teeth: float) -> tuple[float, float, float]:
    """Mass, inertia and pitch radius of a gear as a solid disc of its pitch diameter."""
    r = spec.gear_module_m * teeth / 2.0
    m = spec.density_kg_m3 * math.pi * r**2 * spec.gear_face_width_m
    return m, axial_cylinder_inertia(m, r), r


def _fixed_parts(spec: DeviceSpec, body: BodyModel) -> list[Part]:
    """Parts that do not depend on the four-bar's link lengths, for one leg plus the HAT."""
    rho = spec.density_kg_m3
    lt, ls = body.thigh.length_m, body.shank.length_m
    parts: list[Part] = []
    for kind, holder, length in (("thigh", spec.thigh_holder, lt),
                                 ("shank", spec.shank_holder, ls)):
        r, t, h, ratio = holder
        m, i = tube_inertia(rho, r, t, h)
        parts.append(Part(f"{kind}_holder", kind, m, ratio * length, i))
    a, b, t, h, above = spec.belt
    m, i = elliptic_band_inertia(rho, a, b, t, h)
    parts.append(Part("waist_belt", "hat", m, above, i))
    w, th = spec.link_width_m, spec.link_thickness_m
    link = {}
    for kind, given, length in (("thigh", spec.thigh_link_length_m, lt),
                                ("shank", spec.shank_link_length_m, ls)):
        link[kind] = length if given is None else given
        if link[kind] > length + 1e-12:
            raise ValueError(
                f"device.links.{kind}_length_mm {1e3 * link[kind]:g} is longer than the "
                f"body's {kind} ({1e3 * length:g} mm): give the body's length or 'segment'")
    m, i = bar_inertia(rho, link["thigh"], w, th)
    parts.append(Part("thigh_link", "thigh", float(m), link["thigh"] / 2.0, float(i)))
    m, i = bar_inertia(rho, link["shank"], w, th)
    parts.append(Part("shank_link", "shank", float(m), ls - link["shank"] / 2.0, float(i)))
    mp, ip = _pin(spec)
    parts.append(Part("knee_pin", "thigh", mp, 0.0, ip))
    parts.append(Part("hip_pin", "thigh", mp, lt, ip))
    return parts


def _fourbar_parts(spec: DeviceSpec, body: BodyModel, s_m: Any, p_m: Any, q_m: Any, l_m: Any,
                   pinion_teeth: Any, gear_ratio: Any) -> list[tuple[str, str, Any, Any, Any]]:
    """Four-bar, gear and drive parts of one leg as (name, segment, m, x, I), vectorised."""
    rho, w, th = spec.density_kg_m3, spec.link_width_m, spec.link_thickness_m
    ls = body.shank.length_m
    out: list[tuple[str, str, Any, Any, Any]] = []
    m, i = bar_inertia(rho, s_m, w, th)
    out.append(("fixed_link_ab", "thigh", m, s_m / 2.0, i))
    m, _ = bar_inertia(rho, p_m, w, th)
    out.append(("crank_bc", "thigh", m, s_m, 0.0 * m))
    m, _ = bar_inertia(rho, q_m, w, th)
    out.append(("coupler_cd_at_b", "thigh", m / 2.0, s_m, 0.0 * m))
    out.append(("coupler_cd_at_d", "shank", m / 2.0, ls - l_m, 0.0 * m))
    m, i = bar_inertia(rho, l_m, w, th)
    out.append(("shank_link_da", "shank", m, ls - l_m / 2.0, i))
    mp, ip = _pin(spec)
    out.append(("pins_b_c", "thigh", 2.0 * mp + 0.0 * s_m, s_m, 2.0 * ip + 0.0 * s_m))
    out.append(("pin_d", "shank", mp + 0.0 * l_m, ls - l_m, ip + 0.0 * l_m))
    teeth = np.asarray(pinion_teeth, dtype=float)
    crank_teeth = teeth * np.asarray(gear_ratio, dtype=float)
    r_p = spec.gear_module_m * teeth / 2.0
    r_g = spec.gear_module_m * crank_teeth / 2.0
    m_g = rho * math.pi * r_g**2 * spec.gear_face_width_m
    out.append(("crank_gear", "thigh", m_g, s_m + 0.0 * m_g, 0.5 * m_g * r_g**2))
    m_p = rho * math.pi * r_p**2 * spec.gear_face_width_m
    drive_x = s_m + r_p + r_g  # the pinion's axis, one centre distance beyond B
    out.append(("pinion", "thigh", m_p, drive_x, 0.5 * m_p * r_p**2))
    out.append(("motor", "thigh", spec.motor_mass_kg + 0.0 * m_p, drive_x,
                axial_cylinder_inertia(spec.motor_mass_kg, spec.motor_radius_m) + 0.0 * m_p))
    out.append(("gearhead", "thigh", spec.gearhead_mass_kg + 0.0 * m_p, drive_x,
                axial_cylinder_inertia(spec.gearhead_mass_kg, spec.gearhead_radius_m)
                + 0.0 * m_p))
    return out


def device_parts(spec: DeviceSpec, body: BodyModel,
                 mechanism: fb.FourBarDesign | None = None) -> list[Part]:
    """Every part of one leg's brace plus the belt, placed on ``body``'s segments.

    ``mechanism`` (a scalar :class:`.fourbar.FourBarDesign`) adds the four-bar, its pins and
    gears, the motor and the gearhead; without it only the braces, belt, uprights and the knee
    and hip pins are included.
    """
    parts = _fixed_parts(spec, body)
    if mechanism is not None:
        for name, seg, m, x, i in _fourbar_parts(
                spec, body, float(mechanism.fixed_link_s_m), float(mechanism.crank_p_m),
                float(mechanism.coupler_q_m), float(mechanism.shank_link_l_m),
                float(mechanism.pinion_teeth), float(mechanism.gear_ratio)):
            parts.append(Part(name, seg, float(m), float(x), float(i)))
    for p in parts:
        length = body.segment(p.segment).length_m
        if not -1e-12 <= p.position_m <= length + 1e-12:
            raise ValueError(f"device part {p.name} at {p.position_m:.4f} m lies outside the "
                             f"{p.segment} (0..{length:.4f} m)")
    return parts


def body_with_device(body: BodyModel, parts: list[Part]) -> BodyModel:
    """``body`` with each segment merged with its device parts (paper assumption 4).

    Both legs carry the same brace (``parts`` lists one leg's and the HAT's parts). Each
    segment's new mass, COM (still on its axis) and COM inertia come from
    :func:`.anthropometry.composite_on_axis`.
    """
    updated: dict[str, SegmentParameters] = {}
    for kind in DEVICE_SEGMENTS:
        seg = body.segment(kind)
        mine = [p for p in parts if p.segment == kind]
        if not mine:
            continue
        m, x, i = composite_on_axis([(seg.mass_kg, seg.com_m, seg.inertia_kg_m2)]
                                    + [(p.mass_kg, p.position_m, p.inertia_kg_m2) for p in mine])
        updated[kind] = replace(seg, mass_kg=m, inertia_kg_m2=i, com_ratio=x / seg.length_m)
    added = sum(p.mass_kg * (1 if p.segment == "hat" else 2) for p in parts)
    return replace(body, **updated,
                   source=f"{body.source} + orthosis {added:.3f} kg (core.device)")


# --- the optimiser's cheap path ---------------------------------------------------------------


def segment_moments(parts: list[tuple[str, str, Any, Any, Any]]
                    ) -> dict[str, tuple[Any, Any, Any]]:
    """Per segment: total mass, first moment ``sum m x`` and second moment about the segment's
    origin ``sum (I + m x^2)`` of (name, segment, m, x, I) parts."""
    out: dict[str, tuple[Any, Any, Any]] = {}
    for _, seg, m, x, i in parts:
        m0, s0, j0 = out.get(seg, (0.0, 0.0, 0.0))
        out[seg] = (m0 + m, s0 + m * x, j0 + i + m * x**2)
    return out


def design_mass_moments(spec: DeviceSpec, body: BodyModel, design: fb.FourBarDesign
                        ) -> dict[str, tuple[NDArray, NDArray, NDArray]]:
    """The design-dependent device parts of one leg as moments on thigh and shank, shape (P,).

    For a :class:`.fourbar.FourBarDesign` holding a population (fields of shape (P,)) or one
    design: ``{"thigh": (mass_kg, first_moment_kg_m, second_moment_kg_m2), "shank": ...}``
    about each segment's origin (knee for the thigh, ankle for the shank). A few array
    operations per population, no kinematics: see :class:`.mass_sensitivity.MassSensitivity`
    for turning them into knee torques and DBM.
    """
    s = np.atleast_1d(np.asarray(design.fixed_link_s_m, dtype=float))
    args = [np.broadcast_to(np.asarray(getattr(design, k), dtype=float), s.shape)
            for k in ("crank_p_m", "coupler_q_m", "shank_link_l_m", "pinion_teeth",
                      "gear_ratio")]
    moments = segment_moments(_fourbar_parts(spec, body, s, *args))
    return {k: tuple(np.broadcast_to(np.asarray(v, dtype=float), s.shape).copy()
                     for v in moments[k]) for k in ("thigh", "shank")}
