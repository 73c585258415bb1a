"""Scene specifications: frozen dataclasses, read from TOML (``tomllib``) and validated.

A spec is a TOML file with a few top-level keys (``name``, ``description``, ``seed``) and one table per
section below. Every key has a type and an allowed range; unknown keys, wrong types and out-of-range
values raise ``ValueError`` naming the key, the allowed range and the file. Keys left out take the
defaults written here, so a user spec only states what differs. Built-in specs live in
``scenes/specs/*.toml`` and are shipped as package data.

Ranges ``[lo, hi]`` (e.g. ``radius_m = [0.1, 0.3]``) are drawn uniformly per tree.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = [
    "SceneSpec", "AreaSpec", "TreesSpec", "CanopySpec", "DistractorsSpec", "UndergrowthSpec",
    "GroundSpec", "SkySpec", "LightingSpec", "CameraSpec", "TraversalSpec", "OdometrySpec",
    "CoverSpec", "SensorSpec", "SPECIES", "list_scenes", "load_scene", "spec_from_dict",
]

#: Bark looks the texture generator knows (``sim/_textures.py``).
SPECIES = ("beech", "oak", "birch", "pine", "plane", "street")


def _f(default, lo, hi, doc, unit=""):
    """A float field with its allowed closed range."""
    return field(default=default, metadata={"kind": "float", "range": (lo, hi), "doc": doc, "unit": unit})


def _i(default, lo, hi, doc):
    return field(default=default, metadata={"kind": "int", "range": (lo, hi), "doc": doc})


def _pair(default, lo, hi, doc, unit=""):
    """A ``[min, max]`` range of floats, both within [lo, hi], min <= max."""
    return field(default=default, metadata={"kind": "pair", "range": (lo, hi), "doc": doc, "unit": unit})


def _xy(default, lo, hi, doc, unit=""):
    """An ``[x, y]`` pair of floats, each within [lo, hi]."""
    return field(default=default, metadata={"kind": "xy", "range": (lo, hi), "doc": doc, "unit": unit})


def _triple(default, lo, hi, doc, unit=""):
    """An ``[a, b, c]`` triple of floats, each within [lo, hi]."""
    return field(default=default, metadata={"kind": "triple", "range": (lo, hi), "doc": doc, "unit": unit})


def _choice(default, choices, doc):
    return field(default=default, metadata={"kind": "choice", "choices": tuple(choices), "doc": doc})


def _bool(default, doc):
    return field(default=default, metadata={"kind": "bool", "doc": doc})


@dataclass(frozen=True)
class AreaSpec:
    """The square-ish patch of ground the scene fills, centred on the world origin."""

    size_m: tuple = _xy((40.0, 40.0), 5.0, 500.0, "extent in x and y", "m")


@dataclass(frozen=True)
class TreesSpec:
    """Trunk layout and shape."""

    count: int = _i(25, 0, 2000, "number of trees (unless density_per_ha is given)")
    density_per_ha: float = _f(0.0, 0.0, 5000.0, "trees per hectare; > 0 sets count from area.size_m", "1/ha")
    placement: str = _choice("uniform", ("uniform", "poisson", "rows"),
                             "uniform: independent; poisson: Poisson-disc (min_spacing_m); "
                             "rows: street rows at y = +-row_offset_m")
    min_spacing_m: float = _f(2.0, 0.0, 50.0, "minimum distance between trunk axes", "m")
    row_offset_m: float = _f(4.0, 0.5, 100.0, "rows placement: distance of each row from the x axis", "m")
    radius_m: tuple = _pair((0.12, 0.35), 0.03, 1.5, "trunk radius at the ground", "m")
    height_m: tuple = _pair((5.0, 10.0), 1.0, 40.0, "trunk height (axis length up to the crown)", "m")
    taper: tuple = _pair((0.5, 0.75), 0.1, 1.0, "top radius / ground radius")
    max_lean_deg: float = _f(6.0, 0.0, 15.0, "largest lean of a trunk from the vertical", "deg")
    clear_path_m: float = _f(1.5, 0.0, 20.0, "keep trunk axes at least this far from the path", "m")
    near_path_count: int = _i(0, 0, 500, "extra trees beside the path, inside clear_path_m (wide in the image)")
    near_path_m: tuple = _pair((0.5, 1.0), 0.05, 20.0, "near-path trees: gap from the path to the trunk's "
                               "surface", "m")
    species: dict = field(default_factory=lambda: {"beech": 1.0},
                          metadata={"kind": "weights", "choices": SPECIES, "range": (0.0, 1000.0),
                                    "doc": "relative weights of bark looks"})


@dataclass(frozen=True)
class CanopySpec:
    """Crowns (clusters of leafy ellipsoids) and branches."""

    enabled: bool = _bool(True, "give trees crowns")
    start_fraction: tuple = _pair((0.6, 0.75), 0.1, 1.0, "crown bottom as a fraction of trunk height")
    radius_m: tuple = _pair((1.8, 3.2), 0.3, 10.0, "crown radius", "m")
    branches: tuple = _pair((2.0, 4.0), 0.0, 12.0, "number of visible branches per tree")
    low_branches: tuple = _pair((0.0, 0.0), 0.0, 12.0, "number of branches and fork arms per tree below "
                                "the crown")
    low_branch_height_m: tuple = _pair((0.5, 2.0), 0.1, 20.0, "height where a low branch leaves the trunk", "m")


@dataclass(frozen=True)
class DistractorsSpec:
    """Trunk-like objects that are not trees (kind != "tree" in trees.csv, never in the trunk mask)."""

    lamp_posts: int = _i(0, 0, 500, "lamp posts")
    sign_poles: int = _i(0, 0, 500, "sign poles")
    bins: int = _i(0, 0, 500, "litter bins")
    building_fronts: int = _i(0, 0, 200, "building facades (strong vertical edges)")
    placement: str = _choice("scatter", ("scatter", "street"),
                             "scatter: anywhere; street: poles and bins on the tree rows, facades behind")
    building_setback_m: float = _f(9.0, 1.0, 200.0, "street placement: distance of facades from the x axis", "m")


@dataclass(frozen=True)
class UndergrowthSpec:
    """Bushes and rocks, some of them at trunk bases (hiding them partly)."""

    bushes: int = _i(0, 0, 5000, "bushes")
    rocks: int = _i(0, 0, 5000, "rocks")
    near_trunk_fraction: float = _f(0.5, 0.0, 1.0, "fraction placed against a trunk")
    bush_radius_m: tuple = _pair((0.3, 0.8), 0.05, 5.0, "bush radius", "m")
    rock_radius_m: tuple = _pair((0.15, 0.45), 0.05, 3.0, "rock radius", "m")


@dataclass(frozen=True)
class CoverSpec:
    """Grass or dry litter growing around trunk feet, hiding their bottom centimetres."""

    foot_fraction: float = _f(0.0, 0.0, 1.0, "fraction of trees with a tuft around the foot (0 = none)")
    height_m: tuple = _pair((0.05, 0.2), 0.01, 1.0, "tuft height", "m")
    blades: int = _i(40, 4, 400, "blades per tuft")
    spread_m: float = _f(0.1, 0.0, 1.0, "blades stand up to this far out from the trunk's surface", "m")
    look: str = _choice("grass", ("grass", "dry"), "grass: greens; dry: straw and brown litter")


@dataclass(frozen=True)
class GroundSpec:
    """Ground texture."""

    kind: str = _choice("grass", ("grass", "litter", "moss", "pavement"), "ground look")
    trunk_colour_share: float = _f(0.1, 0.0, 0.6, "fraction of ground texels painted in trunk colours")
    match_trunk_luminance: bool = _bool(False, "scale ground and sky to the mean trunk luminance "
                                               "(equal intensity, different chroma)")


@dataclass(frozen=True)
class SkySpec:
    """Sky dome and distance haze."""

    kind: str = _choice("clear", ("clear", "overcast", "dusk"), "sky look")
    fog: bool = _bool(False, "haze that fades far objects")
    fog_start_m: float = _f(20.0, 0.0, 1000.0, "haze start", "m")
    fog_end_m: float = _f(80.0, 1.0, 2000.0, "haze end (opaque)", "m")


@dataclass(frozen=True)
class LightingSpec:
    """A sun (directional light) and ambient light."""

    sun_elevation_deg: float = _f(50.0, 5.0, 90.0, "sun elevation", "deg")
    sun_azimuth_deg: float = _f(135.0, -360.0, 360.0, "sun azimuth from world x, counter-clockwise", "deg")
    sun_intensity: float = _f(0.8, 0.0, 1.0, "sun diffuse intensity")
    ambient: float = _f(0.3, 0.0, 1.0, "ambient intensity")
    shadows: bool = _bool(True, "hard shadows from the sun")


@dataclass(frozen=True)
class CameraSpec:
    """The robot's camera (docs/formats.md frames)."""

    width: int = _i(640, 32, 4096, "image width")
    height: int = _i(480, 24, 4096, "image height")
    fovy_deg: float = _f(50.0, 10.0, 120.0, "vertical field of view", "deg")
    height_m: float = _f(1.0, 0.1, 5.0, "optical centre above the ground", "m")
    pitch_deg: float = _f(5.0, -30.0, 45.0, "downward pitch (positive looks down)", "deg")
    antialias_samples: int = _i(0, 0, 8, "multisample anti-aliasing samples (each costs render time on a CPU)")
    blur_sigma_px: float = _f(0.5, 0.0, 3.0, "Gaussian optical blur of the RGB image (0 = none)", "px")


@dataclass(frozen=True)
class TraversalSpec:
    """The robot's path (closed, repeated if the frames outlast one lap)."""

    path: str = _choice("loop", ("loop", "figure8", "stadium"),
                        "loop: ellipse; figure8: lemniscate through the centre; stadium: straights and half circles")
    size_m: tuple = _xy((24.0, 18.0), 1.0, 500.0, "path extent in x and y", "m")
    speed_m_s: float = _f(1.0, 0.05, 20.0, "forward speed", "m/s")
    frame_dt_s: float = _f(0.2, 0.01, 10.0, "time between frames", "s")
    frames: int = _i(300, 1, 1_000_000, "number of frames")
    start_phase: float = _f(0.0, 0.0, 1.0, "start point as a fraction of one lap")
    clockwise: bool = _bool(False, "drive the path clockwise")


@dataclass(frozen=True)
class OdometrySpec:
    """Wheel odometry noise; variances grow linearly with distance travelled (and with turning).

    Per step with true motion (dx, dy, dtheta) and distance d = |(dx, dy)|:
    e_x, e_y ~ N(0, xy_sigma_per_sqrt_m^2 d), e_theta ~ N(0, theta_sigma_per_sqrt_m^2 d +
    theta_sigma_per_sqrt_rad^2 |dtheta|), plus a systematic scale error on dx, dy.
    """

    xy_sigma_per_sqrt_m: float = _f(0.02, 0.0, 1.0, "translation noise", "m/sqrt(m)")
    theta_sigma_per_sqrt_m: float = _f(0.005, 0.0, 1.0, "heading noise per distance", "rad/sqrt(m)")
    theta_sigma_per_sqrt_rad: float = _f(0.02, 0.0, 1.0, "heading noise per turn", "rad/sqrt(rad)")
    scale_error: float = _f(0.0, -0.2, 0.2, "systematic translation scale error (0.01 = reads 1 % long)")


@dataclass(frozen=True)
class SensorSpec:
    """Camera and sensor effects on the rendered image (``sim/_sensor.py``); every default is off."""

    defocus_px: float = _f(0.0, 0.0, 10.0, "defocus blur: radius of the blur disk", "px")
    motion_blur_px: float = _f(0.0, 0.0, 40.0, "motion blur: length of the blur line", "px")
    motion_blur_deg: float = _f(0.0, -180.0, 180.0, "motion blur direction from the image u axis", "deg")
    vignetting: float = _f(0.0, 0.0, 1.0, "fraction of the brightness lost in the image corners")
    exposure_gain: float = _f(1.0, 0.1, 8.0, "exposure: linear gain on the image (1 = as rendered)")
    white_balance: tuple = _triple((1.0, 1.0, 1.0), 0.2, 5.0, "white balance: gains on r, g, b")
    read_noise_dn: float = _f(0.0, 0.0, 50.0, "read noise: standard deviation", "DN")
    shot_noise_dn: float = _f(0.0, 0.0, 10.0, "photon noise: variance per DN of signal (DN per electron)", "DN")
    gamma: float = _f(1.0, 0.2, 5.0, "tone curve x^(1/gamma) (1 = as rendered)")
    jpeg_quality: int = _i(0, 0, 100, "JPEG compression quality (0 = none)")


_SECTIONS = {
    "area": AreaSpec, "trees": TreesSpec, "canopy": CanopySpec, "distractors": DistractorsSpec,
    "undergrowth": UndergrowthSpec, "ground": GroundSpec, "sky": SkySpec, "lighting": LightingSpec,
    "camera": CameraSpec, "traversal": TraversalSpec, "odometry": OdometrySpec, "cover": CoverSpec,
    "sensor": SensorSpec,
}
_TOP = ("name", "description", "seed")


@dataclass(frozen=True)
class SceneSpec:
    """A validated scene: top-level name, description and seed, and one frozen section per table."""

    name: str = "scene"
    description: str = ""
    seed: int = 0
    area: AreaSpec = field(default_factory=AreaSpec)
    trees: TreesSpec = field(default_factory=TreesSpec)
    canopy: CanopySpec = field(default_factory=CanopySpec)
    distractors: DistractorsSpec = field(default_factory=DistractorsSpec)
    undergrowth: UndergrowthSpec = field(default_factory=UndergrowthSpec)
    ground: GroundSpec = field(default_factory=GroundSpec)
    sky: SkySpec = field(default_factory=SkySpec)
    lighting: LightingSpec = field(default_factory=LightingSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    traversal: TraversalSpec = field(default_factory=TraversalSpec)
    odometry: OdometrySpec = field(default_factory=OdometrySpec)
    cover: CoverSpec = field(default_factory=CoverSpec)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    source: str = field(default="<dict>", compare=False)

    def to_dict(self) -> dict:
        """The resolved spec as plain JSON-able data (``run.json``'s ``scene``); round-trips via
        :func:`spec_from_dict`."""
        out: dict[str, Any] = {"name": self.name, "description": self.description, "seed": int(self.seed)}
        for sec in _SECTIONS:
            d = {}
            for f in dataclasses.fields(getattr(self, sec)):
                v = getattr(getattr(self, sec), f.name)
                d[f.name] = list(v) if isinstance(v, tuple) else (dict(v) if isinstance(v, dict) else v)
            out[sec] = d
        return out

    def replace(self, **changes) -> "SceneSpec":
        """A copy with top-level fields or whole sections replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def with_overrides(self, *, frames=None, size=None, seed=None) -> "SceneSpec":
        """A copy with the usual command-line overrides applied and re-validated."""
        d = self.to_dict()
        if frames is not None:
            d["traversal"]["frames"] = frames
        if size is not None:
            d["camera"]["width"], d["camera"]["height"] = size
        if seed is not None:
            d["seed"] = seed
        return spec_from_dict(d, source=f"{self.source} (with overrides)")


# ---------------------------------------------------------------------------------------- validation
def _bad(source, key, expected, got):
    return ValueError(f"{source}: {key}: expected {expected}, got {got!r}")


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_value(f: dataclasses.Field, v, key: str, source: str):
    md = f.metadata
    kind = md["kind"]
    if kind in ("float", "int"):
        lo, hi = md["range"]
        if kind == "int" and not (isinstance(v, int) and not isinstance(v, bool)):
            raise _bad(source, key, f"an integer in [{lo}, {hi}]", v)
        if kind == "float" and not _num(v):
            raise _bad(source, key, f"a number in [{lo}, {hi}]", v)
        if not (math.isfinite(v) and lo <= v <= hi):
            raise _bad(source, key, f"a value in [{lo}, {hi}]", v)
        return float(v) if kind == "float" else int(v)
    if kind == "pair":
        lo, hi = md["range"]
        if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(_num(x) for x in v)):
            raise _bad(source, key, f"[min, max] with {lo} <= min <= max <= {hi}", v)
        a, b = float(v[0]), float(v[1])
        if not (lo <= a <= b <= hi):
            raise _bad(source, key, f"[min, max] with {lo} <= min <= max <= {hi}", v)
        return (a, b)
    if kind == "xy":
        lo, hi = md["range"]
        if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(_num(x) and lo <= x <= hi for x in v)):
            raise _bad(source, key, f"[x, y] with each in [{lo}, {hi}]", v)
        return (float(v[0]), float(v[1]))
    if kind == "triple":
        lo, hi = md["range"]
        if not (isinstance(v, (list, tuple)) and len(v) == 3 and all(_num(x) and lo <= x <= hi for x in v)):
            raise _bad(source, key, f"[a, b, c] with each in [{lo}, {hi}]", v)
        return tuple(float(x) for x in v)
    if kind == "choice":
        if v not in md["choices"]:
            raise _bad(source, key, f"one of {list(md['choices'])}", v)
        return v
    if kind == "bool":
        if not isinstance(v, bool):
            raise _bad(source, key, "true or false", v)
        return v
    if kind == "weights":
        lo, hi = md["range"]
        if not isinstance(v, dict) or not v:
            raise _bad(source, key, f"a table of weights over {list(md['choices'])}", v)
        out = {}
        for name, w in v.items():
            if name not in md["choices"]:
                raise _bad(source, f"{key}.{name}", f"a species among {list(md['choices'])}", name)
            if not (_num(w) and lo <= w <= hi):
                raise _bad(source, f"{key}.{name}", f"a weight in [{lo}, {hi}]", w)
            out[name] = float(w)
        if sum(out.values()) <= 0:
            raise _bad(source, key, "weights with a positive sum", v)
        return out
    raise AssertionError(kind)  # pragma: no cover


def _section(cls, data, name: str, source: str):
    if not isinstance(data, dict):
        raise _bad(source, f"[{name}]", "a table", data)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{source}: [{name}]: unknown key {unknown[0]!r}; allowed keys: {sorted(fields)}")
    kw = {k: _check_value(fields[k], v, f"{name}.{k}", source) for k, v in data.items()}
    return cls(**kw)


def spec_from_dict(data: dict, source: str = "<dict>") -> SceneSpec:
    """Validate a spec given as nested dicts (a parsed TOML file or ``SceneSpec.to_dict()``).

    Raises
    ------
    ValueError
        On an unknown key, a wrong type or an out-of-range value, naming the key, the allowed range
        and ``source``; also on inconsistent values across keys (e.g. fog_start_m >= fog_end_m).
    """
    if not isinstance(data, dict):
        raise TypeError(f"data: expected a dict, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_TOP) - set(_SECTIONS))
    if unknown:
        raise ValueError(f"{source}: unknown key {unknown[0]!r}; allowed top-level keys: "
                         f"{sorted(_TOP)} and tables {sorted(_SECTIONS)}")
    kw: dict[str, Any] = {"source": source}
    for k in ("name", "description"):
        if k in data:
            if not isinstance(data[k], str):
                raise _bad(source, k, "a string", data[k])
            kw[k] = data[k]
    if "seed" in data:
        s = data["seed"]
        if not (isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**32):
            raise _bad(source, "seed", f"an integer in [0, {2**32 - 1}]", s)
        kw["seed"] = int(s)
    for name, cls in _SECTIONS.items():
        if name in data:
            kw[name] = _section(cls, data[name], name, source)
    spec = SceneSpec(**kw)
    if spec.trees.density_per_ha > 0:
        n = int(round(spec.trees.density_per_ha * spec.area.size_m[0] * spec.area.size_m[1] / 1e4))
        if "count" in data.get("trees", {}) and data["trees"]["count"] != n:   # (to_dict output agrees)
            raise ValueError(f"{source}: trees.density_per_ha: give either trees.count or trees.density_per_ha "
                             f"(> 0), not both (they disagree: {data['trees']['count']} vs {n} trees)")
        if n > 2000:
            raise ValueError(f"{source}: trees.density_per_ha: gives {n} trees over area.size_m; expected at "
                             f"most 2000 (the trees.count range [0, 2000])")
        spec = dataclasses.replace(spec, trees=dataclasses.replace(spec.trees, count=n))
    if spec.sky.fog and spec.sky.fog_start_m >= spec.sky.fog_end_m:
        raise ValueError(f"{source}: sky.fog_start_m: expected a value below sky.fog_end_m "
                         f"({spec.sky.fog_end_m}), got {spec.sky.fog_start_m}")
    return spec


# ---------------------------------------------------------------------------------------- loading
def _builtin_dir():
    return resources.files("scenes") / "specs"


def list_scenes() -> list[str]:
    """Names of the built-in scenes, sorted."""
    return sorted(p.name[:-5] for p in _builtin_dir().iterdir() if p.name.endswith(".toml"))


def describe_scene(name: str) -> str:
    """The one-line description of a built-in scene."""
    return load_scene(name).description


def load_scene(name_or_path) -> SceneSpec:
    """Load a built-in scene by name, or a user spec from a ``.toml`` path.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        A name from :func:`list_scenes` or the path of a TOML file in the same format.

    Returns
    -------
    SceneSpec
        The validated spec; ``source`` records where it came from.

    Raises
    ------
    ValueError
        Unknown scene name, missing file, malformed TOML (with the parser's line and column), or a
        spec error (see :func:`spec_from_dict`).
    """
    if isinstance(name_or_path, SceneSpec):
        return name_or_path
    if not isinstance(name_or_path, (str, Path)):
        raise TypeError(f"name_or_path: expected a scene name or a path, got {type(name_or_path).__name__}")
    s = str(name_or_path)
    is_path = isinstance(name_or_path, Path) or s.endswith(".toml") or "/" in s
    if is_path:
        p = Path(s)
        if not p.is_file():
            raise ValueError(f"scene file {s!r} does not exist (built-in scenes: {', '.join(list_scenes())})")
        raw, source = p.read_bytes(), str(p)
    else:
        res = _builtin_dir() / f"{s}.toml"
        if not res.is_file():
            raise ValueError(f"unknown scene {s!r}; built-in scenes: {', '.join(list_scenes())} "
                             f"(or give the path of a .toml file)")
        raw, source = res.read_bytes(), f"{s}.toml (built-in)"
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{source}: malformed TOML: {exc}") from None
    if not is_path and "name" not in data:
        data["name"] = s
    if is_path and "name" not in data:
        data["name"] = Path(s).stem
    return spec_from_dict(data, source=source)
