"""Every file a stage can read, whatever is selected or loaded: what no output may replace.

A stage reads more than the layers it composes now: the layers of variants that are not
selected, payloads that are not loaded, value clips, textures (of materials, of lights: a
DomeLight's ``inputs:texture:file``), IES profiles and the textures a MaterialX document
names. A file the stage would read under another selection is still the user's asset, so
:func:`stage_inputs` gathers them all (USD's own dependency walk, ``UsdUtils``, over every
layer, plus the stage's open layers) and :meth:`Inputs.check` refuses an output that is one
of them, by any name or link (:func:`usdrad.files.check_not_input`).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

from pxr import Sdf, Tf, UsdUtils

from ..files import check_not_input
from .stage import layer_files


@dataclass
class Inputs:
    """The files a set of stages can read.

    Attributes
    ----------
    stages : list of str
        The stages asked about (named in messages).
    layers : list of str
        Real paths of USD layers (every sublayer, reference, payload, variant's layer, clip).
    assets : list of str
        Real paths of other files (textures, light textures, IES profiles, MaterialX files).
    missing : list of str
        Paths the stages name that do not exist (anchored at the layer that names them, or
        at the root layer's directory for a search path): an output there would become an
        input.
    """

    stages: list[str]
    layers: list[str] = field(default_factory=list)
    assets: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)

    def check(self, output: str, what: str = "output") -> None:
        """Refuse ``output`` if it is one of these files (UsdradError naming it)."""
        check_not_input(output, self.layers, self.assets, " and ".join(self.stages), what,
                        self.missing)

    def add(self, other: Inputs) -> Inputs:
        self.stages += [s for s in other.stages if s not in self.stages]
        self.layers += [f for f in other.layers if f not in self.layers]
        self.assets += [f for f in other.assets if f not in self.assets]
        self.missing += [f for f in other.missing if f not in self.missing]
        return self


def _real(path: str) -> str:
    """The file behind a resolved path (the package of ``pkg.usdz[inner]``)."""
    if path.endswith("]") and "[" in path:
        path = path[:path.index("[")]
    return os.path.realpath(path)


def _mtlx_files(path: str) -> list[str]:
    """Files a MaterialX document names: ``filename`` inputs (with the ``fileprefix`` of
    their enclosing elements) and the documents it includes. Unreadable documents give []."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return []
    out: list[str] = []
    base = os.path.dirname(path)

    def visit(el, prefix: str) -> None:
        prefix = prefix + el.get("fileprefix", "") if el.get("fileprefix") else prefix
        tag = el.tag.rsplit("}", 1)[-1]
        if tag == "input" and el.get("type") == "filename" and el.get("value"):
            value = el.get("value")
            out.append(os.path.join(base, prefix + value))
        elif tag == "include" and el.get("href"):
            out.append(os.path.join(base, el.get("href")))
        for child in el:
            visit(child, prefix)

    visit(root, "")
    return out


def stage_inputs(path: str, stage=None) -> Inputs:
    """Every file the stage at ``path`` can read (see the module's docstring).

    ``stage``, when given, is the stage already open on ``path``: its used layers are added
    (a layer reached only through composition the dependency walk cannot see)."""
    inputs = Inputs([path])
    layers: list[str] = []
    assets: list[str] = []
    with Tf.DiagnosticTrap() as trap:   # unresolvable assets are the stage's own business
        try:
            found, others, unresolved = UsdUtils.ComputeAllDependencies(
                Sdf.AssetPath(str(path)))
            layers += [ly.realPath for ly in found if ly is not None and ly.realPath]
            assets += [str(a) for a in others]
            base = os.path.dirname(os.path.abspath(path))
            inputs.missing += [os.path.realpath(os.path.join(base, str(u))) for u in unresolved
                               if str(u) and "<UDIM>" not in str(u) and "://" not in str(u)]
        except Tf.ErrorException:
            pass        # the caller's open_stage says what is wrong with the file itself
        trap.Clear()
    if stage is not None:
        layers += layer_files(stage)
    layers.append(str(path))
    for f in list(layers) + list(assets):
        if f.lower().endswith(".mtlx"):
            assets += _mtlx_files(_real(f))
    for f in layers:
        r = _real(f)
        if r not in inputs.layers:
            inputs.layers.append(r)
    for f in assets:
        r = _real(f)
        if r not in inputs.layers and r not in inputs.assets:
            inputs.assets.append(r)
    return inputs
