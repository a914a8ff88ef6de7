"""Task scenes as data: `sim/scenes/<name>.yaml` lists the static geometry, the free objects, the
regions and conditions of success and failure, the randomisation, and the expert's plan. This module
reads a scene file and draws one randomised instance of it from a seed; no scene needs code of its own.

Randomisation, all of it named in the file:
- `choices`: each picks one option per episode; an option may mirror (about a plane x = a or y = a)
  or shift the items that say `varies_with: <choice>`, and items may appear only `when: {choice: option}`.
  Options listed under `held_out` are never drawn for demonstrations (e.g. an unseen object kind).
- `offsets`: named uniform random offsets ([low, high] per axis) that items share with `offset: <name>`
  (or a list of names, whose offsets add up).
- `initial_length` and the base pose jitter (with the robot's own randomisation in physics.yaml).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from panovine.config_file import ConfigError, Document, Fields, plain, read_yaml
from panovine.sim.geometry import SHAPE_KINDS, Shape, rotation_from_euler_deg
from panovine.sim.objects import FreeObject

SCENES_DIR = Path(__file__).with_name("scenes")
FAILURE_ALWAYS = ("stuck", "timeout", "exhausted")


def scene_names() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.yaml"))


def scene_path(name: str) -> Path:
    path = SCENES_DIR / f"{name}.yaml"
    if not path.exists():
        raise ConfigError(f"no scene named {name!r} (known: {', '.join(scene_names())})")
    return path


def write_scene_variant(name: str, directory: Path, suffix: str, change: Callable[[dict], None]) -> Path:
    """A copy of scene `name` in `directory` (as `<name>_<suffix>.yaml`), its data edited in place by `change`."""
    spec = plain(read_yaml(scene_path(name)).data)
    change(spec)
    path = Path(directory) / f"{name}_{suffix}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def write_scene_with_time_limit(name: str, seconds: float, directory: Path) -> Path:
    """A copy of scene `name` in `directory` with another time limit: short smoke runs and tests."""
    return write_scene_variant(name, directory, f"{seconds:g}s", lambda spec: spec.update(time_limit=seconds))


@dataclass(frozen=True)
class Placement:
    """How an item moves with the episode's draw: which choice mirrors/shifts it, which shared offset
    it takes, and which options it appears under."""

    varies_with: str | None = None
    offsets: tuple[str, ...] = ()
    when: tuple[tuple[str, str], ...] = ()

    @classmethod
    def read(cls, fields: Fields, choices: dict, offsets: dict) -> "Placement":
        varies_with = fields.raw("varies_with", None)
        if varies_with is not None and varies_with not in choices:
            raise fields.error("varies_with", f"no choice named {varies_with!r}")
        names = fields.raw("offset", [])
        names = [names] if isinstance(names, str) else names
        if not isinstance(names, list):
            raise fields.error("offset", f"expected an offset name or a list of them, got {names!r}")
        for name in names:
            if name not in offsets:
                raise fields.error("offset", f"no offset named {name!r}")
        when = []
        if fields.has("when"):
            cond = fields.sub("when")
            for name in cond.keys():
                if name not in choices:
                    raise cond.error(name, "no such choice")
                option = cond.text(name)
                if option not in choices[name].options:
                    raise cond.error(name, f"choice {name} has no option {option!r}")
                when.append((name, option))
            cond.finish()
        return cls(varies_with, tuple(names), tuple(when))


@dataclass(frozen=True)
class ChoiceOption:
    mirror_axis: int | None = None  # 0 for x, 1 for y
    mirror_about: float = 0.0
    shift: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class Choice:
    options: dict[str, ChoiceOption]
    held_out: tuple[str, ...] = ()


@dataclass(frozen=True)
class ElementSpec:
    name: str
    kind: str
    center: np.ndarray
    size: np.ndarray
    rpy_deg: np.ndarray
    color: np.ndarray
    texture: str | None
    placement: Placement


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    role: str
    kind: str
    center_xy: np.ndarray
    ground_z: float
    size: np.ndarray
    yaw_deg: float
    color: np.ndarray
    placement: Placement


@dataclass(frozen=True)
class RegionSpec:
    center: np.ndarray
    half: np.ndarray
    placement: Placement


@dataclass(frozen=True)
class Condition:
    """`tip_in` a region, or any object of a role `knocked` over."""

    tip_in: RegionSpec | None = None
    knocked: str | None = None


@dataclass(frozen=True)
class FailureSpec:
    reason: str
    condition: Condition


@dataclass(frozen=True)
class SceneSpec:
    name: str
    description: str
    time_limit: float
    stuck_seconds: float
    base_position: np.ndarray  # (2,)
    base_heading_deg: float
    initial_length: tuple[float, float]
    choices: dict[str, Choice]
    offsets: dict[str, np.ndarray]  # name -> (3, 2) [low, high] per axis
    elements: tuple[ElementSpec, ...]
    objects: tuple[ObjectSpec, ...]
    success: Condition
    failures: tuple[FailureSpec, ...]
    expert: dict[str, Any]  # the plan, read by panovine.sim.expert
    side_view_axis: int  # the horizontal axis the side schematic runs along (0 = x, 1 = y)

    @classmethod
    def load(cls, name_or_path: str | Path) -> "SceneSpec":
        path = Path(name_or_path)
        if path.suffix not in (".yaml", ".yml"):
            path = scene_path(str(name_or_path))
        document = read_yaml(path, name=path.name)
        spec = cls.read(document.fields())
        document.close()
        return spec

    @classmethod
    def from_mapping(cls, data: Any, source: str) -> "SceneSpec":
        return cls.read(Document(data, source).fields())

    @classmethod
    def read(cls, top: Fields) -> "SceneSpec":
        choices: dict[str, Choice] = {}
        if top.has("choices"):
            choice_fields = top.sub("choices")
            for cname in choice_fields.keys():
                cf = choice_fields.sub(cname)
                options = {}
                of = cf.sub("options")
                for oname in of.keys():
                    opt = of.sub(oname, {})
                    options[oname] = _read_option(opt)
                    opt.finish()
                of.finish()
                if not options:
                    raise cf.error("options", "needs at least one option")
                held_out = tuple(cf.raw("held_out", []))
                for h in held_out:
                    if h not in options:
                        raise cf.error("held_out", f"no option {h!r}")
                if len(held_out) == len(options):
                    raise cf.error("held_out", "cannot hold out every option")
                choices[cname] = Choice(options, held_out)
                cf.finish()
            choice_fields.finish()
        offsets: dict[str, np.ndarray] = {}
        if top.has("offsets"):
            off_fields = top.sub("offsets")
            for oname in off_fields.keys():
                ranges = off_fields.raw(oname)
                arr = np.asarray(ranges, dtype=float) if isinstance(ranges, list) else None
                if arr is None or arr.shape != (3, 2) or np.any(arr[:, 1] < arr[:, 0]):
                    raise off_fields.error(oname, "expected three [low, high] ranges (x, y, z)")
                offsets[oname] = arr
            off_fields.finish()

        def placement(f: Fields) -> Placement:
            return Placement.read(f, choices, offsets)

        def color(f: Fields) -> np.ndarray:
            c = f.vector("color", 3)
            if np.any(c < 0) or np.any(c > 1):
                raise f.error("color", "RGB components must lie in 0..1")
            return c

        elements = []
        for f in top.sub_items("elements"):
            kind = f.text("shape", choices=SHAPE_KINDS)
            elements.append(
                ElementSpec(
                    name=f.text("name"),
                    kind=kind,
                    center=f.vector("center", 3),
                    size=_read_size(f, kind),
                    rpy_deg=f.vector("rpy_deg", 3, [0, 0, 0]),
                    color=color(f),
                    texture=f.text("texture", None, choices=("checker",)),
                    placement=placement(f),
                )
            )
            f.finish()
        objects = []
        for f in top.sub_items("objects") if top.has("objects") else []:
            kind = f.text("shape", choices=("box", "cylinder"))
            objects.append(
                ObjectSpec(
                    name=f.text("name"),
                    role=f.text("role"),
                    kind=kind,
                    center_xy=f.vector("position", 2),
                    ground_z=f.number("ground_z", 0.0),
                    size=_read_size(f, kind),
                    yaw_deg=f.number("yaw_deg", 0.0),
                    color=color(f),
                    placement=placement(f),
                )
            )
            f.finish()
        roles = {o.role for o in objects}

        def condition(f: Fields) -> Condition:
            if f.has("tip_in") == f.has("knocked"):
                raise f.error(None, "give exactly one of tip_in, knocked")
            if f.has("tip_in"):
                r = f.sub("tip_in")
                region = RegionSpec(r.vector("center", 3), r.vector("half", 3), placement(r))
                r.finish()
                return Condition(tip_in=region)
            role = f.text("knocked")
            if role not in roles:
                raise f.error("knocked", f"no object has role {role!r}")
            return Condition(knocked=role)

        success_fields = top.sub("success")
        success = condition(success_fields)
        success_fields.finish()
        failures = []
        for f in top.sub_items("failures") if top.has("failures") else []:
            reason = f.text("reason")
            if reason in FAILURE_ALWAYS:
                raise f.error("reason", f"{reason!r} is always checked; name scene-specific failures only")
            failures.append(FailureSpec(reason, condition(f)))
            f.finish()
        base = top.sub("base")
        initial = top.vector("initial_length", 2)
        spec = cls(
            name=top.text("name"),
            description=top.text("description", default=""),
            time_limit=top.number("time_limit", minimum=1),
            stuck_seconds=top.number("stuck_seconds", minimum=0.1),
            base_position=base.vector("position", 2),
            base_heading_deg=base.number("heading_deg", 0.0),
            initial_length=(float(initial[0]), float(initial[1])),
            choices=choices,
            offsets=offsets,
            elements=tuple(elements),
            objects=tuple(objects),
            success=success,
            failures=tuple(failures),
            expert=top.raw("expert", {}),
            side_view_axis="xy".index(top.text("side_view", "x", choices=("x", "y"))),
        )
        base.finish()
        top.finish()
        if not 0 < spec.initial_length[0] <= spec.initial_length[1]:
            raise top.error("initial_length", "expected [low, high] with 0 < low <= high")
        return spec


def _read_size(f: Fields, kind: str) -> np.ndarray:
    if kind == "box":
        return f.vector("half", 3)
    if kind == "cylinder":
        r, h = f.number("radius", minimum=1e-4), f.number("half_height", minimum=1e-4)
        return np.array([r, r, h])
    r = f.number("radius", minimum=1e-4)
    return np.array([r, r, r])


def _read_option(f: Fields) -> ChoiceOption:
    if f.has("mirror"):
        m = f.sub("mirror")
        axis = m.text("axis", choices=("x", "y"))
        about = m.number("about")
        m.finish()
        return ChoiceOption(mirror_axis="xy".index(axis), mirror_about=about, shift=f.vector("shift", 3, [0, 0, 0]))
    return ChoiceOption(shift=f.vector("shift", 3, [0, 0, 0]))


@dataclass(frozen=True)
class Region:
    center: np.ndarray
    half: np.ndarray

    def contains(self, point: np.ndarray) -> bool:
        return bool(np.all(np.abs(np.asarray(point) - self.center) <= self.half))


@dataclass(frozen=True)
class SceneElement:
    name: str
    shape: Shape
    color: np.ndarray
    texture: str | None


@dataclass(frozen=True)
class SceneInstance:
    """One randomised draw of a scene: geometry in world coordinates, ready for physics and rendering."""

    spec: SceneSpec
    picks: dict[str, str]  # choice -> option drawn
    elements: tuple[SceneElement, ...]
    objects: tuple[FreeObject, ...]  # fresh objects: the physics moves them
    success: Condition
    success_region: Region | None
    failures: tuple[tuple[str, Condition, Region | None], ...]
    base_position: np.ndarray  # (3,) on the ground, body radius up
    base_heading: float  # rad
    initial_length: float
    transform: "Transform"

    def element(self, name: str) -> SceneElement:
        for e in self.elements:
            if e.name == name:
                return e
        raise KeyError(name)


class Transform:
    """Applies an episode's picks and offsets to points and rotations of items that vary."""

    def __init__(self, spec: SceneSpec, picks: dict[str, str], offsets: dict[str, np.ndarray]):
        self.spec, self.picks, self.offsets = spec, picks, offsets

    def included(self, placement: Placement) -> bool:
        return all(self.picks[name] == option for name, option in placement.when)

    def point(self, p: np.ndarray, placement: Placement) -> np.ndarray:
        p = np.asarray(p, float).copy()
        for name in placement.offsets:
            p = p + self.offsets[name]
        if placement.varies_with is not None:
            option = self.spec.choices[placement.varies_with].options[self.picks[placement.varies_with]]
            if option.mirror_axis is not None:
                p[option.mirror_axis] = 2 * option.mirror_about - p[option.mirror_axis]
            p = p + option.shift
        return p

    def rotation(self, r: np.ndarray, placement: Placement) -> np.ndarray:
        if placement.varies_with is None:
            return r
        option = self.spec.choices[placement.varies_with].options[self.picks[placement.varies_with]]
        if option.mirror_axis is None:
            return r
        m = np.eye(3)
        m[option.mirror_axis, option.mirror_axis] = -1
        return m @ r @ m  # a mirrored solid keeps its size; its axes reflect

    def direction(self, v: np.ndarray, placement: Placement) -> np.ndarray:
        """A direction (not a point): mirrored like the items, never shifted or offset."""
        v = np.asarray(v, float).copy()
        if self.mirrors(placement):
            option = self.spec.choices[placement.varies_with].options[self.picks[placement.varies_with]]
            v[option.mirror_axis] = -v[option.mirror_axis]
        return v

    def mirrors(self, placement: Placement) -> bool:
        if placement.varies_with is None:
            return False
        return self.spec.choices[placement.varies_with].options[self.picks[placement.varies_with]].mirror_axis is not None


def cycled_picks(spec: SceneSpec, index: int, demonstration: bool = True) -> dict[str, str]:
    """Layout number `index` of a cycle through every combination of the scene's options (held-out
    ones skipped for demonstrations): the first choice changes fastest, so any run of consecutive
    indices covers the combinations as evenly as its length allows (demonstrations balanced over the
    scene, not left to the draws)."""
    picks = {}
    for name, choice in spec.choices.items():
        options = [o for o in choice.options if not (demonstration and o in choice.held_out)]
        picks[name] = options[index % len(options)]
        index //= len(options)
    return picks


def scene_vector_names(spec: SceneSpec) -> list[str]:
    """What each entry of `scene_vector` means."""
    names = [f"{name}={option}" for name, choice in spec.choices.items() for option in choice.options]
    names += [f"offset {name} {axis}" for name in spec.offsets for axis in "xyz"]
    names += [f"{o.name} {what}" for o in spec.objects for what in ("x", "y", "present")]
    return names


def scene_vector(scene: SceneInstance) -> np.ndarray:
    """The privileged description of a drawn scene, one fixed-length vector per scene spec: per choice
    a one-hot of the option drawn (held-out options included), per shared offset its three values, per
    object of the spec the centre of its footprint and whether it is present. Only the privileged
    upper bound of the benchmark reads it; a vision policy must find the same out from its views."""
    spec = scene.spec
    parts = [[1.0 if scene.picks[name] == option else 0.0 for option in choice.options] for name, choice in spec.choices.items()]
    parts += [list(scene.transform.offsets[name]) for name in spec.offsets]
    placed = {o.name: o.start_xy for o in scene.objects}
    parts += [[*placed[o.name], 1.0] if o.name in placed else [0.0, 0.0, 0.0] for o in spec.objects]
    return np.array([v for part in parts for v in part], np.float32)


def draw_scene(spec: SceneSpec, rng: np.random.Generator, demonstration: bool = True,
               fixed_picks: dict[str, str] | None = None) -> SceneInstance:
    """One randomised instance. `demonstration=True` never draws held-out options; `fixed_picks`
    forces options by name (an evaluation of the held-out object, a view of a chosen layout)."""
    fixed_picks = dict(fixed_picks or {})
    picks = {}
    for name, choice in spec.choices.items():
        # One uniform draw per choice, used or not, so that forcing an option or holding one out
        # leaves the rest of the episode as it was.
        u = rng.random()
        if name in fixed_picks:
            if fixed_picks[name] not in choice.options:
                raise ConfigError(f"{spec.name}: choice {name} has no option {fixed_picks[name]!r}")
            picks[name] = fixed_picks.pop(name)
            continue
        options = [o for o in choice.options if not (demonstration and o in choice.held_out)]
        picks[name] = options[min(int(u * len(options)), len(options) - 1)]
    if fixed_picks:
        raise ConfigError(f"{spec.name}: no choice named {next(iter(fixed_picks))!r}")
    offsets = {name: rng.uniform(r[:, 0], r[:, 1]) for name, r in spec.offsets.items()}
    transform = Transform(spec, picks, offsets)

    elements = []
    for e in spec.elements:
        if not transform.included(e.placement):
            continue
        rotation = transform.rotation(rotation_from_euler_deg(*e.rpy_deg), e.placement)
        center = transform.point(e.center, e.placement)
        elements.append(SceneElement(e.name, Shape(e.kind, rotation, center, e.size.copy()), e.color, e.texture))
    objects = []
    for o in spec.objects:
        if not transform.included(o.placement):
            continue
        xy = transform.point(np.array([*o.center_xy, o.ground_z]), o.placement)
        yaw = np.deg2rad(o.yaw_deg)
        if transform.mirrors(o.placement):
            yaw = -yaw
        objects.append(FreeObject(o.name, o.role, o.kind, o.size.copy(), o.color, xy[:2], o.ground_z, float(yaw)))

    def region(cond: Condition) -> Region | None:
        if cond.tip_in is None:
            return None
        r = cond.tip_in
        if not transform.included(r.placement):
            return None
        return Region(transform.point(r.center, r.placement), r.half.copy())

    failures = tuple((f.reason, f.condition, region(f.condition)) for f in spec.failures)
    return SceneInstance(
        spec=spec,
        picks=picks,
        elements=tuple(elements),
        objects=tuple(objects),
        success=spec.success,
        success_region=region(spec.success),
        failures=failures,
        base_position=np.array([*spec.base_position, 0.0]),
        base_heading=float(np.deg2rad(spec.base_heading_deg)),
        initial_length=float(rng.uniform(*spec.initial_length)),
        transform=transform,
    )
