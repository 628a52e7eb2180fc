"""Every bake setting, its default and its check, in one place.

:class:`BakeSettings` is what a bake is asked to do. The command line builds one from its
flags (:mod:`usdrad.cli.bake_command`), the API from keywords (:func:`usdrad.bake`), a prim with the
``RadiosityAPI`` overrides some per prim (:meth:`BakeSettings.prim_overrides`), and the bake
layer records it (:meth:`BakeSettings.provenance`). A value out of range is refused when the
settings are made, naming the flag (or the prim attribute) that set it.

What belongs to one method or one basis is declared where it lives: a method's options
are :class:`Option` declarations in its module (checked by :func:`usdrad.methods.check`
when a bake starts), a basis name is read by :func:`usdrad.bases.parse`; this module,
below both, knows only the shape of an :class:`Option`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, fields

from .errors import UsdradError

#: Estimation methods (:mod:`usdrad.methods` registers one estimator for each name).
METHODS = ("auto", "pathtrace", "gather", "galerkin", "shoot")
#: Deepest quadtree level (element corners are exact dyadic integers of 24 bits).
MAX_LEVEL = 22
#: Most samples per element (or per vertex): beyond, a bake is a reference run for days.
MAX_SAMPLES = 1 << 24
NORMS = ("local", "mean")
ALLOCATIONS = ("neyman", "element", "area", "area-aware")
CLUSTERS = ("smooth", "faces", "off")
MAX_THREADS = 1024
#: A bake of more elements than this writes binary ``.usdc`` unless an output is named
#: (a 354k-element bake is 86 MB as text, 16 MB as crate).
USDC_ELEMENTS = 100_000
#: Methods that can bake to a noise target (``--target-error``).
TARGET_METHODS = ("auto", "pathtrace", "shoot")
MAX_SEED = (1 << 64) - 1
COMPOSE_EXTENSIONS = (".usda", ".usdc", ".usd")
#: ``usdrad report``'s sweep when none is named (:mod:`usdrad.report`).
REPORT_DEFAULTS = dict(methods=("pathtrace",), bases=("constant", "bilinear"), levels=(1, 2, 3),
                       samples=(16, 64, 256))
#: Samples-per-element advantage of the report's reference over the most accurate sweep point.
REF_FACTOR = 32


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _int_in(name: str, v, lo: int, hi: int | None, what: str = "", optional=False,
            flag=True):
    if v is None and optional:
        return
    if not _is_int(v) or v < lo or (hi is not None and v > hi):
        span = f"in {lo}..{hi}" if hi is not None else f"of {lo} or more"
        raise UsdradError(f"{_flag(name) if flag else name} must be an integer {span}{what}, "
                          f"got {v!r}")


def _choice(name: str, v, options) -> None:
    if v not in options:
        raise UsdradError(f"{_flag(name)} must be one of {', '.join(options)}, got {v!r}")


#: Settings that only mean something with ``adaptive``.
ADAPTIVE_OPTIONS = ("tolerance", "min_level", "max_level", "max_elements", "norm",
                    "max_samples_factor")
#: What a ``RadiosityAPI`` prim may override: attribute -> setting.
PRIM_ATTRIBUTES = {"usdrad:bake": "bake", "usdrad:basis": "basis", "usdrad:minLevel": "min_level",
                   "usdrad:maxLevel": "max_level", "usdrad:tolerance": "tolerance",
                   "usdrad:samples": "samples"}


@dataclass(frozen=True)
class Option:
    """A setting one method takes, declared beside the method (its module's ``OPTIONS``;
    :mod:`usdrad.methods` collects them): the CLI flag, the check and the refusal with
    another method all come from this declaration.

    Attributes
    ----------
    name : str
        The setting's name, a keyword of :class:`BakeSettings` and :func:`usdrad.bake`
        (``solver_tolerance``); its flag is ``--solver-tolerance`` where ``flag``.
    default
        The value when the setting is not given (None: the method decides).
    help : str
        What it does (the flag's help text; ``%(default)s`` is the default).
    keyword : str
        The method's keyword argument it is passed as (default: ``name``).
    kind : type
        ``int``, ``float`` or ``str``.
    lo, hi : number or None
        Bounds of a number (inclusive; exclusive both with ``open``); None: unbounded.
    choices : tuple of str
        The values a ``str`` setting may take.
    flag : bool
        Whether ``usdrad bake`` has a flag for it (else only the Python API sets it).
    """

    name: str
    default: object
    help: str
    keyword: str = ""
    kind: type = int
    lo: float | None = None
    hi: float | None = None
    open: bool = False
    choices: tuple = ()
    flag: bool = True

    @property
    def label(self) -> str:
        """How messages name it: its flag, or the setting where it has none."""
        return _flag(self.name) if self.flag else self.name

    @property
    def target(self) -> str:
        """The method's keyword argument."""
        return self.keyword or self.name

    def check(self, value) -> None:
        """Raise UsdradError naming :attr:`label` unless ``value`` is one this option takes
        (None where the default is None)."""
        if value is None and self.default is None:
            return
        if self.choices:
            if value not in self.choices:
                raise UsdradError(f"{self.label} must be one of {', '.join(self.choices)}, "
                                  f"got {value!r}")
        elif self.kind is int:
            _int_in(self.label, value, self.lo, self.hi, flag=False)
        elif self.open:
            if not (_is_real(value) and self.lo < value < self.hi):
                raise UsdradError(f"{self.label} must lie in ({self.lo:g}, {self.hi:g}), "
                                  f"got {value!r}")
        elif not (_is_real(value) and math.isfinite(value)
                  and (self.lo is None or value >= self.lo)
                  and (self.hi is None or value <= self.hi)):
            raise UsdradError(f"{self.label} must be a number in {self.lo}..{self.hi}, "
                              f"got {value!r}")


@dataclass(frozen=True, init=False)
class BakeSettings:
    """What a bake is asked to do. Checked when made: a bad value raises UsdradError.

    Attributes
    ----------
    method : str
        ``auto`` (shooting and path tracing picked or mixed per element by their measured
        efficiency), ``pathtrace`` (path-traced B at stratified points, projected onto the
        basis), ``shoot`` (particles from the emitters, deposited where they land),
        ``gather`` (one bounce over a coarse path-traced solution) or ``galerkin``
        (transport matrix by cosine rays, solved iteratively).
    basis : str
        ``constant``, ``bilinear``, ``bilinear-nodal``, ``legendre:K`` (K = 0..3),
        ``haar[:EPS]``: a name, read once by :func:`usdrad.bases.parse` when a bake
        starts (the kinds of basis live in :mod:`usdrad.bases`).
    level : int or "auto"
        Uniform quadtree depth (4**level elements per patch), or per patch about 1/32 of the
        scene diagonal across (``auto``).
    samples : int
        Samples per element (per vertex for ``bilinear-nodal``; per probed child when
        ``adaptive``); ``shoot`` shoots this many particles per element (their sum),
        ``auto`` reaches the error of this many path samples at least cost.
    target_error : float or None
        Keep sampling, in rounds, the elements whose relative standard error (luminance)
        is above this, until all are below or ``time_limit`` / ``max_samples`` is reached.
    time_limit : float or None
        Seconds after which no new round starts (``target_error``).
    max_samples : int or None
        Most samples any element takes (particles: this times the elements).
    seed : int
        Random seed, 0 .. 2**64 - 1; the same seed gives bit-identical results for any
        thread count.
    threads : int or None
        Worker threads (None: every core).
    time : float or None
        Time code to bake at (None: the frame a viewer shows first, the stage's
        ``startTimeCode`` when it states one, else its first time sample when it animates,
        else the default time; :func:`usdrad.bake.bake_time`).
    validate, preview, expand_instancers, clamp : bool
        UsdValidation of the composed result; a preview-material variant; bake
        PointInstancer instances as geometry; clamp the field non-negative.
    per_light : bool
        Also write one ``primvars:radiosity:light:<name>`` (and its stderr) per light (and
        ``emission`` for emissive geometry), summing to the radiosity minus emission
        (``--method pathtrace`` only; docs/lights.md).
    exact_lights : bool
        Next-event estimation at each path's first vertex samples untextured planar emitters
        (at most 16 triangles) in proportion to their exact unoccluded light (Lambert's
        polygon formula): no first-vertex direct-light noise outside penumbrae, about 1.3x
        the bake time; pays where direct light is most of the noise (the Howell box: 0.83x
        the time to equal noise; the Cornell box: 1.1-1.2x; docs/lights.md).
    allocation : str
        Share of the sample budget per element: ``neyman`` (a pilot, then by relative
        spread; path-traced constant bakes, else ``element``), ``element``, ``area``,
        ``area-aware``.
    clusters : str
        Faces below the element size (``level="auto"``, ``pathtrace``, ``constant``; with
        ``adaptive`` cut where the light asks): grouped into face clusters written on the
        asset's own topology as a
        smooth ``vertex`` primvar (``smooth``), or per source face (``faces``, ``uniform``);
        ``off``: one element per face, written as the element mesh (docs/elements.md).
    adaptive, tolerance, min_level, max_level, max_elements, norm, max_samples_factor
        Adaptive refinement (:mod:`usdrad.refine`).
    options : tuple of (name, value)
        The method options given, as keywords like the rest (``BakeSettings(method=
        "galerkin", solver="jacobi")``; :meth:`option` reads one). Each method declares its
        own (:class:`Option`, :mod:`usdrad.methods`): ``gather`` takes ``coarse_level``,
        ``coarse_samples``, ``galerkin`` takes ``solver``, ``solver_tolerance``,
        ``max_iterations``. Their values, and a non-default one given with another method,
        are checked against those declarations when a bake starts
        (:func:`usdrad.methods.check`), before the stage is read.
    compose : str or None
        Also write the wrapper stage ``subLayers = [bake, source]`` with the source's stage
        metadata here (:mod:`usdrad.writer.wrapper`; ``.usda``, ``.usdc`` or ``.usd``).
    compose_preview : bool
        Select the preview variant in that wrapper (needs ``compose`` and ``preview``).
    """

    method: str = "pathtrace"
    basis: str = "constant"
    level: int | str = "auto"
    samples: int = 256
    target_error: float | None = None
    time_limit: float | None = None
    max_samples: int | None = None
    seed: int = 0
    threads: int | None = None
    time: float | None = None
    validate: bool = True
    preview: bool = False
    expand_instancers: bool = False
    clamp: bool = False
    per_light: bool = False
    exact_lights: bool = False
    allocation: str = "neyman"
    clusters: str = "smooth"
    adaptive: bool = False
    tolerance: float = 0.05
    min_level: int = 1
    max_level: int = 6
    max_elements: int | None = None
    norm: str = "local"
    max_samples_factor: int = 8
    compose: str | None = None
    compose_preview: bool = False
    options: tuple = ()

    def __init__(self, **keywords):
        """Every setting by keyword; a keyword that is none of the fields above is a method
        option (kept in :attr:`options`, checked by :func:`usdrad.methods.check`)."""
        given = dict(keywords.pop("options", ()))
        for f in fields(self):
            if f.name != "options":
                object.__setattr__(self, f.name, keywords.pop(f.name, f.default))
        given.update(keywords)
        object.__setattr__(self, "options", tuple(sorted(given.items())))
        self._check()

    @classmethod
    def from_keywords(cls, base: BakeSettings | None = None, **keywords) -> BakeSettings:
        """Settings from keyword arguments (over ``base``, default the defaults)."""
        return dataclasses.replace(base or cls(), **keywords)

    @classmethod
    def general(cls) -> tuple[str, ...]:
        """The names of the settings every bake has (method options aside)."""
        return tuple(f.name for f in fields(cls) if f.name != "options")

    def option(self, name: str, default=None):
        """The method option ``name`` as given, else ``default``."""
        return dict(self.options).get(name, default)

    def without_options(self) -> BakeSettings:
        """These settings with no method option given (each method's defaults)."""
        return dataclasses.replace(self, options=())

    def replace(self, **keywords) -> BakeSettings:
        return BakeSettings.from_keywords(self, **keywords)

    # ------------------------------------------------------------------ checks

    def _check(self) -> None:
        if self.method not in METHODS:
            raise UsdradError(f"unknown method {self.method!r} ({', '.join(METHODS)})")
        if self.level != "auto":
            _int_in("level", self.level, 0, MAX_LEVEL, " or 'auto'")
        _int_in("samples", self.samples, 1, MAX_SAMPLES)
        if self.target_error is not None and not (
                _is_real(self.target_error) and 0 < self.target_error < 1):
            raise UsdradError("--target-error must be a relative error in (0, 1), e.g. 0.01, "
                              f"got {self.target_error!r}")
        if self.time_limit is not None and not (
                _is_real(self.time_limit) and math.isfinite(self.time_limit)
                and self.time_limit > 0):
            raise UsdradError(f"--time-limit must be a positive number of seconds, got "
                              f"{self.time_limit!r}")
        _int_in("max_samples", self.max_samples, 1, MAX_SAMPLES, optional=True)
        if self.max_samples is not None and self.max_samples < self.samples:
            raise UsdradError(f"--max-samples {self.max_samples} is below --samples "
                              f"{self.samples}")
        for name in ("time_limit", "max_samples"):
            if getattr(self, name) is not None and self.target_error is None:
                raise UsdradError(f"{_flag(name)} limits --target-error; give a target")
        if self.target_error is not None and self.method not in TARGET_METHODS:
            raise UsdradError(f"--target-error works with --method "
                              f"{', '.join(TARGET_METHODS)}, not {self.method}")
        _int_in("seed", self.seed, 0, MAX_SEED)
        _int_in("threads", self.threads, 1, MAX_THREADS, optional=True)
        if self.time is not None and not (_is_real(self.time) and math.isfinite(self.time)):
            raise UsdradError(f"--time must be a finite time code, got {self.time!r}")
        for name in ("validate", "preview", "expand_instancers", "clamp", "adaptive",
                     "per_light", "exact_lights"):
            if not isinstance(getattr(self, name), bool):
                raise UsdradError(f"{_flag(name)} is a switch (True or False), "
                                  f"got {getattr(self, name)!r}")
        _choice("allocation", self.allocation, ALLOCATIONS)
        _choice("clusters", self.clusters, CLUSTERS)
        if not (_is_real(self.tolerance) and math.isfinite(self.tolerance) and self.tolerance > 0):
            raise UsdradError(f"--tolerance must be a positive number, got {self.tolerance!r}")
        _int_in("min_level", self.min_level, 0, MAX_LEVEL)
        _int_in("max_level", self.max_level, 0, MAX_LEVEL)
        if self.min_level > self.max_level:
            raise UsdradError(f"--min-level {self.min_level} exceeds --max-level {self.max_level}")
        _int_in("max_elements", self.max_elements, 1, None, optional=True)
        _choice("norm", self.norm, NORMS)
        _int_in("max_samples_factor", self.max_samples_factor, 1, MAX_SAMPLES)
        self._check_compose()

    def _check_compose(self) -> None:
        if self.compose is not None and (not isinstance(self.compose, str) or
                                         not self.compose.endswith(COMPOSE_EXTENSIONS)):
            raise UsdradError("--compose must name a .usda, .usdc or .usd file, got "
                              f"{self.compose!r}")
        if not isinstance(self.compose_preview, bool):
            raise UsdradError(f"--compose-preview is a switch (True or False), got "
                              f"{self.compose_preview!r}")
        if self.compose_preview and not (self.compose and self.preview):
            raise UsdradError("--compose-preview selects the preview variant in the --compose "
                              "wrapper: it needs --compose PATH and --preview")

    # ------------------------------------------------------------------ per prim

    @staticmethod
    def prim_overrides(values: dict, file: str, prim: str) -> dict:
        """Check a prim's ``RadiosityAPI`` values (attribute name -> value, as authored) and
        return them as settings: ``{"samples": 64, ...}``. A bad value raises UsdradError
        naming the file, the prim and the attribute."""
        out = {}
        for attr, value in values.items():
            key = PRIM_ATTRIBUTES[attr]
            try:
                if key == "bake":
                    if not isinstance(value, bool):
                        raise UsdradError(f"must be true or false, got {value!r}")
                elif key == "basis":   # a name: usdrad.plan reads it (usdrad.bases.parse)
                    value = str(value)
                elif key == "tolerance":
                    value = float(value)
                    if not (math.isfinite(value) and value > 0):
                        raise UsdradError(f"must be a positive number, got {value!r}")
                else:
                    lo, hi = (1, MAX_SAMPLES) if key == "samples" else (0, MAX_LEVEL)
                    if not _is_int(value) or not lo <= value <= hi:
                        raise UsdradError(f"must be an integer in {lo}..{hi}, got {value!r}")
                    value = int(value)
            except UsdradError as exc:
                raise UsdradError(f"{attr} {exc.message}", file=file, prim=prim) from None
            out[key] = value
        if out.get("min_level", 0) > out.get("max_level", MAX_LEVEL):
            raise UsdradError(f"usdrad:minLevel {out['min_level']} exceeds usdrad:maxLevel "
                              f"{out['max_level']}", file=file, prim=prim)
        return out

    # ------------------------------------------------------------------ what is recorded

    def provenance(self) -> dict:
        """The settings as the bake layer records them (camelCase keys, no None)."""
        out = dict(method=self.method, basis=self.basis, level=self.level,
                   samples=self.samples, seed=self.seed,
                   timeCode=self.time if self.time is not None else "default",
                   preview=self.preview, expandInstancers=self.expand_instancers,
                   adaptive=self.adaptive)
        if self.per_light:
            out.update(perLight=True)
        if self.exact_lights:
            out.update(exactLights=True)
        if self.adaptive:
            out.update(tolerance=self.tolerance, minLevel=self.min_level,
                       maxLevel=self.max_level, norm=self.norm,
                       maxSamplesFactor=self.max_samples_factor)
            if self.max_elements is not None:
                out["maxElements"] = self.max_elements
        if self.target_error is not None:
            out["targetError"] = self.target_error
            for key, name in (("timeLimit", "time_limit"), ("maxSamples", "max_samples")):
                if getattr(self, name) is not None:
                    out[key] = getattr(self, name)
        if self.clamp:
            out["clamp"] = True
        if self.allocation != "neyman":
            out["allocation"] = self.allocation
        if self.clusters != "smooth":
            out["clusters"] = self.clusters
        return out
