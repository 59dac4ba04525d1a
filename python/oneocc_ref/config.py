"""The network configuration (docs/network.md section 1): load, validate, presets.

    cfg = load_config("configs/tiny.json")     # a path
    cfg = preset("tiny")                       # configs/tiny.json of this repository
    cfg = Config.from_dict(d)                  # a parsed JSON object

Unknown keys, missing keys and wrong types are errors (`ConfigError`), as on the Rust side.
`Config` keeps the plain dict (`cfg.raw`) and the JSON text it was read from (`cfg.text`, what
the exporter writes into the weights' metadata); the typed fields below are read-only views.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Where the presets live: `../../configs` relative to this package (python/oneocc_ref ->
#: repository root / configs). Install the package editable (`pip install -e python`).
CONFIG_DIR = (Path(__file__).resolve().parent / ".." / ".." / "configs").resolve()

#: The exposure of a config without the (optional) `exposure` key.
DEFAULT_EXPOSURE = "fixed"

#: Number of classes (empty included) of each class set.
CLASS_COUNTS = {"h3o": 11, "quadocc": 7}

#: The scales the 2D decoder produces and the decoder width index of each.
DECODER_SCALES = (16, 8, 4)

#: Cartesian dims count epsilon, as `voxel::CartesianGrid::new` (floor((hi - lo) / d + eps)).
COUNT_EPS = 1e-9


class ConfigError(ValueError):
    """A configuration that does not follow docs/network.md section 1."""


def _keys(obj: Any, where: str, required: set[str]) -> dict:
    if not isinstance(obj, dict):
        raise ConfigError(f"{where}: expected an object, got {type(obj).__name__}")
    unknown = set(obj) - required
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}")
    missing = required - set(obj)
    if missing:
        raise ConfigError(f"{where}: missing key(s) {sorted(missing)}")
    return obj


def _int(v: Any, where: str, lo: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{where}: expected an integer, got {v!r}")
    if v < lo:
        raise ConfigError(f"{where}: must be >= {lo}, got {v}")
    return v


def _num(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def _choice(v: Any, where: str, choices: tuple[str, ...]) -> str:
    if v not in choices:
        raise ConfigError(f"{where}: expected one of {list(choices)}, got {v!r}")
    return v


def _bool(v: Any, where: str) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{where}: expected true/false, got {v!r}")
    return v


def _int_list(v: Any, where: str, n: int | None = None) -> list[int]:
    if not isinstance(v, list) or (n is not None and len(v) != n) or not v:
        raise ConfigError(f"{where}: expected a list of {n or 'some'} integers, got {v!r}")
    return [_int(x, f"{where}[{i}]") for i, x in enumerate(v)]


@dataclass(frozen=True)
class Stage:
    expand: int
    kernel: int
    stride: int
    channels: int
    repeats: int


@dataclass(frozen=True)
class Amoe:
    experts: int
    gate: str
    hidden: int
    reduction: int
    spatial_kernel: int


@dataclass(frozen=True)
class BlockSpec:
    """One MBConv block as built: index `b`, in/expanded/out/SE widths, kernel, stride."""

    index: int
    cin: int
    ce: int
    cout: int
    cs: int
    kernel: int
    stride: int
    expand: int
    cum_stride: int  # cumulative stride after the block


class Config:
    """A validated configuration (docs/network.md section 1)."""

    def __init__(self, raw: dict, text: str | None = None):
        self.raw = raw
        self.text = text if text is not None else json.dumps(raw, indent=2) + "\n"
        self._validate()

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict, text: str | None = None) -> "Config":
        return cls(json.loads(json.dumps(d)), text)

    @classmethod
    def from_json(cls, text: str) -> "Config":
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"not JSON: {e}") from e
        return cls(d, text)

    def replace(self, **changes: Any) -> "Config":
        """A copy with top-level keys replaced (nested objects replaced whole); validated."""
        d = json.loads(json.dumps(self.raw))
        for k, v in changes.items():
            d[k] = v
        return Config(d)

    def to_json(self) -> str:
        return self.text

    # ---- validation ---------------------------------------------------------------------
    def _validate(self) -> None:
        # `exposure` is the one optional key (configs written before it mean DEFAULT_EXPOSURE).
        d = _keys({"exposure": DEFAULT_EXPOSURE, **self.raw}, "config", {
            "name", "classes", "er", "raw", "raw_mount", "grid", "polar", "encoder", "features",
            "gn_groups", "scales", "sampling", "fusion", "gdc", "grid_type", "projection",
            "decoder3d", "amoe", "aux_heads", "exposure"})
        if not isinstance(d["name"], str):
            raise ConfigError("name: expected a string")
        self.name: str = d["name"]
        self.classes: str = _choice(d["classes"], "classes", tuple(CLASS_COUNTS))
        self.n_classes: int = CLASS_COUNTS[self.classes]

        # `er.azimuth_deg` is optional (a forward-centred FoV crop, `oneocc predict --fov`,
        # narrows the full turn); the tables carry the geometry, so only its validity matters
        er = d["er"]
        if isinstance(er, dict):
            er = {"azimuth_deg": [-180.0, 180.0], **er}
        er = _keys(er, "er", {"width", "height", "elevation_deg", "azimuth_deg"})
        az = er["azimuth_deg"]
        if not (isinstance(az, list) and len(az) == 2 and -180.0 <= _num(az[0], "er.azimuth_deg[0]")
                < _num(az[1], "er.azimuth_deg[1]") <= 180.0):
            raise ConfigError(f"er.azimuth_deg: need -180 <= lo < hi <= 180, got {az}")
        self.azimuth_deg = (float(az[0]), float(az[1]))
        self.er_size = (_int(er["width"], "er.width"), _int(er["height"], "er.height"))
        el = er["elevation_deg"]
        if not isinstance(el, list) or len(el) != 2:
            raise ConfigError("er.elevation_deg: expected [lo, hi]")
        self.elevation_deg = (_num(el[0], "er.elevation_deg[0]"), _num(el[1], "er.elevation_deg[1]"))
        if not (-90.0 <= self.elevation_deg[0] < self.elevation_deg[1] <= 90.0):
            raise ConfigError(f"er.elevation_deg: need -90 <= lo < hi <= 90, got {el}")

        if d["raw"] is None:
            self.raw_size = None
        else:
            r = _keys(d["raw"], "raw", {"width", "height"})
            self.raw_size = (_int(r["width"], "raw.width"), _int(r["height"], "raw.height"))
        self.raw_mount: str = _choice(d["raw_mount"], "raw_mount", ("up", "forward"))

        g = _keys(d["grid"], "grid", {"min", "max", "voxel", "levels"})
        if not (isinstance(g["min"], list) and len(g["min"]) == 3 and isinstance(g["max"], list)
                and len(g["max"]) == 3):
            raise ConfigError("grid.min / grid.max: expected [x, y, z]")
        self.grid_min = tuple(_num(v, "grid.min") for v in g["min"])
        self.grid_max = tuple(_num(v, "grid.max") for v in g["max"])
        self.voxel = _num(g["voxel"], "grid.voxel")
        if self.voxel <= 0 or any(lo >= hi for lo, hi in zip(self.grid_min, self.grid_max)):
            raise ConfigError("grid: need voxel > 0 and min < max")
        self.levels = _int(g["levels"], "grid.levels")
        if self.levels != 3:
            raise ConfigError(f"grid.levels: the decoder has three levels, got {self.levels}")
        self.cart_dims0 = tuple(
            int(math.floor((hi - lo) / self.voxel + COUNT_EPS))
            for lo, hi in zip(self.grid_min, self.grid_max))
        for l in range(self.levels):
            if any(n % (1 << l) for n in self.cart_dims0):
                raise ConfigError(f"grid dims {self.cart_dims0} not divisible by 2^{l}")

        p = _keys(d["polar"], "polar", {"rho_bins", "phi_bins"})
        self.polar_bins = (_int(p["rho_bins"], "polar.rho_bins"), _int(p["phi_bins"], "polar.phi_bins"))
        self.polar_dims0 = (self.polar_bins[0], self.polar_bins[1], self.cart_dims0[2])

        e = _keys(d["encoder"], "encoder", {"stem", "stages", "se_ratio", "decoder"})
        self.stem = _int(e["stem"], "encoder.stem")
        if not isinstance(e["stages"], list) or not e["stages"]:
            raise ConfigError("encoder.stages: expected a non-empty list")
        self.stages = []
        for k, s in enumerate(e["stages"]):
            w = f"encoder.stages[{k}]"
            s = _keys(s, w, {"expand", "kernel", "stride", "channels", "repeats"})
            st = Stage(_int(s["expand"], w + ".expand"), _int(s["kernel"], w + ".kernel"),
                       _int(s["stride"], w + ".stride"), _int(s["channels"], w + ".channels"),
                       _int(s["repeats"], w + ".repeats"))
            if st.kernel % 2 == 0:
                raise ConfigError(f"{w}.kernel: must be odd")
            if st.stride not in (1, 2):
                raise ConfigError(f"{w}.stride: must be 1 or 2")
            self.stages.append(st)
        self.se_ratio = _num(e["se_ratio"], "encoder.se_ratio")
        if self.se_ratio < 0:
            raise ConfigError("encoder.se_ratio: must be >= 0")
        self.decoder2d = _int_list(e["decoder"], "encoder.decoder", 3)

        self.features = _int(d["features"], "features")
        self.gn_groups = _int(d["gn_groups"], "gn_groups")
        self.scales = _int_list(d["scales"], "scales")
        if len(set(self.scales)) != len(self.scales) or any(s not in DECODER_SCALES for s in self.scales):
            raise ConfigError(f"scales: distinct entries of {sorted(DECODER_SCALES)}, got {self.scales}")
        for s in self.scales:
            dw = self.decoder_width(s)
            if dw % self.gn_groups:
                raise ConfigError(f"gn_groups {self.gn_groups} does not divide decoder width {dw} (scale {s})")
        self.sampling = _choice(d["sampling"], "sampling", ("bilinear", "nearest"))
        self.fusion = _choice(d["fusion"], "fusion", ("softmax", "sum"))
        self.gdc = _bool(d["gdc"], "gdc")
        self.grid_type = _choice(d["grid_type"], "grid_type", ("cartesian", "polar", "bigrid"))
        self.projection = _choice(d["projection"], "projection", ("er", "raw", "dual"))
        if self.projection in ("raw", "dual") and self.raw_size is None:
            raise ConfigError(f"projection {self.projection!r} needs a `raw` view size")
        self.decoder3d = _int_list(d["decoder3d"], "decoder3d", 3)

        if d["amoe"] is None:
            self.amoe = None
        else:
            a = _keys(d["amoe"], "amoe", {"experts", "gate", "hidden", "reduction", "spatial_kernel"})
            self.amoe = Amoe(_int(a["experts"], "amoe.experts"),
                             _choice(a["gate"], "amoe.gate", ("gradenergy", "uniform", "topk")),
                             _int(a["hidden"], "amoe.hidden"), _int(a["reduction"], "amoe.reduction"),
                             _int(a["spatial_kernel"], "amoe.spatial_kernel"))
            if self.amoe.spatial_kernel % 2 == 0:
                raise ConfigError("amoe.spatial_kernel: must be odd")
        self.aux_heads = _bool(d["aux_heads"], "aux_heads")
        self.exposure: str = _choice(d["exposure"], "exposure", ("fixed", "auto"))

        for v in self.views:
            w, h = self.view_size(v)
            if w % 16 or h % 16:
                raise ConfigError(f"{v}: {w}x{h} not divisible by 16")
        blocks = self.blocks()
        reached = {b.cum_stride for b in blocks}
        for s in (4, 8, 16):
            if s not in reached:
                raise ConfigError(f"encoder: no block ends at cumulative stride {s}")
        if max(reached) > 16:
            raise ConfigError("encoder: blocks past cumulative stride 16 would be unused")

    # ---- derived --------------------------------------------------------------------------
    @property
    def views(self) -> list[str]:
        """The views with an encoder, in the order `er`, `raw`."""
        return {"er": ["er"], "raw": ["raw"], "dual": ["er", "raw"]}[self.projection]

    @property
    def grids(self) -> list[str]:
        """The grids lifted, in the order `cart`, `polar`."""
        return {"cartesian": ["cart"], "polar": ["polar"], "bigrid": ["cart", "polar"]}[self.grid_type]

    def view_size(self, v: str) -> tuple[int, int]:
        """(width, height) of a view."""
        if v == "er":
            return self.er_size
        if v == "raw" and self.raw_size is not None:
            return self.raw_size
        raise KeyError(v)

    def feature_size(self, v: str, s: int) -> tuple[int, int]:
        """(h, w) of scale `s` of view `v`."""
        w, h = self.view_size(v)
        return h // s, w // s

    def decoder_width(self, s: int) -> int:
        """Width of the 2D decoder output at scale `s` (decoder[0] at 16, [1] at 8, [2] at 4)."""
        return self.decoder2d[DECODER_SCALES.index(s)]

    def cart_dims(self, l: int) -> tuple[int, int, int]:
        return tuple(n >> l for n in self.cart_dims0)

    def polar_dims(self, l: int) -> tuple[int, int, int]:
        return tuple(n >> l for n in self.polar_dims0)

    def dims(self, g: str, l: int) -> tuple[int, int, int]:
        return self.cart_dims(l) if g == "cart" else self.polar_dims(l)

    def blocks(self) -> list[BlockSpec]:
        """The MBConv blocks in order, with their widths and strides."""
        out = []
        cin, cum, b = self.stem, 2, 0
        for st in self.stages:
            for r in range(st.repeats):
                stride = st.stride if r == 0 else 1
                cum *= stride
                ce = cin * st.expand
                cs = max(1, int(math.floor(cin * self.se_ratio)))
                out.append(BlockSpec(b, cin, ce, st.channels, cs, st.kernel, stride, st.expand, cum))
                cin = st.channels
                b += 1
        return out

    def taps(self) -> dict[int, int]:
        """Cumulative stride (4, 8, 16) -> index of the last block at that stride."""
        t = {}
        for blk in self.blocks():
            if blk.cum_stride in (4, 8, 16):
                t[blk.cum_stride] = blk.index
        return t

    def tap_channels(self) -> dict[int, int]:
        bl = self.blocks()
        return {s: bl[i].cout for s, i in self.taps().items()}

    def __repr__(self) -> str:
        return f"Config({self.name!r}, projection={self.projection}, grid={self.grid_type})"


def load_config(path: str | Path) -> Config:
    """Reads and validates a configuration file."""
    text = Path(path).read_text()
    return Config.from_json(text)


def preset(name: str) -> Config:
    """A preset of `configs/` by name (`tiny`, `paper-h3o`, `paper-quadocc`)."""
    p = CONFIG_DIR / f"{name}.json"
    if not p.exists():
        raise ConfigError(f"no preset {name!r} in {CONFIG_DIR} "
                          f"(have {sorted(x.stem for x in CONFIG_DIR.glob('*.json'))})")
    return load_config(p)


def preset_names() -> list[str]:
    return sorted(x.stem for x in CONFIG_DIR.glob("*.json"))
