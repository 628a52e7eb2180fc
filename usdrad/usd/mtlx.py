"""MaterialX documents referenced from USD, composed as OpenUSD's UsdMtlx would.

usd-core ships no UsdMtlx file-format plugin, so ``references = @X.mtlx@</MaterialX/Materials>``
(or a payload) is a composition error and the materials it should bring are missing. This
module finds those arcs among a stage's composition errors, reads each document with the
``materialx`` package and authors, in the stage's session layer, the UsdShade prims UsdMtlx
would compose under the referencing prim: one ``Material`` per ``surfacematerial`` (named as
in the document), its surface shader (``info:id`` = the node's nodedef, e.g.
``ND_standard_surface_surfaceshader``) and the node graphs and nodes that feed it, with the
same connections. Material bindings such as ``</Bishop/Materials/M_Bishop_B>`` then resolve
through USD's own rules (direct, per-face GeomSubsets, collections, strength), and the
MaterialX-in-USD reader (:mod:`usdrad.usd.shading`) serves both forms.

Why prims in the session layer rather than a second, neutral material description: one
reader and one set of binding rules for MaterialX authored in USD and in ``.mtlx`` files, and
every consumer of the opened stage (the bake, ``usdrad render``'s texel-resolution drawing)
sees the same materials. The session layer is anonymous and never written, so the input's
layers are untouched. Prims inside instances cannot take session-layer opinions: their
documents are named in a warning and their materials fall back (displayColor or 0.18).
"""

from __future__ import annotations

import os
import re

import MaterialX as mx
from pxr import Gf, Pcp, Sdf, Tf

#: Session-layer ``customLayerData`` keys: the .mtlx files read, and the warnings reading
#: them produced (``"<prim>\t<message>"``), for :mod:`usdrad.usd.stage` to report.
READ_KEY = "usdrad:mtlxRead"
NOTES_KEY = "usdrad:mtlxNotes"

_ARC = re.compile(r"Could not open asset @(?P<file>[^@]+)@ for (?P<arc>reference|payload) "
                  r"introduced by @(?P<layer>[^@]+)@<(?P<path>[^>]+)>")

_TYPES = {
    "float": Sdf.ValueTypeNames.Float, "integer": Sdf.ValueTypeNames.Int,
    "boolean": Sdf.ValueTypeNames.Bool, "string": Sdf.ValueTypeNames.String,
    "filename": Sdf.ValueTypeNames.Asset, "color3": Sdf.ValueTypeNames.Color3f,
    "color4": Sdf.ValueTypeNames.Color4f, "vector2": Sdf.ValueTypeNames.Float2,
    "vector3": Sdf.ValueTypeNames.Float3, "vector4": Sdf.ValueTypeNames.Float4,
    "matrix33": Sdf.ValueTypeNames.Matrix3d, "matrix44": Sdf.ValueTypeNames.Matrix4d,
    "surfaceshader": Sdf.ValueTypeNames.Token, "displacementshader": Sdf.ValueTypeNames.Token,
    "volumeshader": Sdf.ValueTypeNames.Token, "material": Sdf.ValueTypeNames.Token,
}
_GF = {"color3": Gf.Vec3f, "color4": Gf.Vec4f, "vector2": Gf.Vec2f, "vector3": Gf.Vec3f,
       "vector4": Gf.Vec4f}

_LIBRARY = None
_DOCUMENTS: dict = {}


def _library():
    """MaterialX's standard data libraries (nodedefs), loaded once."""
    global _LIBRARY
    if _LIBRARY is None:
        lib = mx.createDocument()
        try:
            mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(),
                             lib)
        except Exception:  # noqa: BLE001 - without the libraries ids follow the naming rule
            pass
        _LIBRARY = lib
    return _LIBRARY


def read_document(path: str):
    """The MaterialX document at ``path`` (cached while the file is unchanged), or the
    reason it cannot be read (a string)."""
    try:
        key = (os.path.realpath(path), os.stat(path).st_mtime_ns)
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if key not in _DOCUMENTS:
        doc = mx.createDocument()
        try:
            mx.readFromXmlFile(doc, path)
            doc.setDataLibrary(_library())
            _DOCUMENTS[key] = doc
        except Exception as exc:  # noqa: BLE001 - any parse failure is the file's
            _DOCUMENTS[key] = f"is not a readable MaterialX document ({str(exc).strip()[:200]})"
    return _DOCUMENTS[key]


def mtlx_arcs(stage) -> list[tuple[str, str, str]]:
    """(referencing prim, .mtlx file, prim path asked for in the document) of every
    reference or payload to an existing ``.mtlx`` file that failed to compose, in order."""
    out = []
    for e in stage.GetCompositionErrors():
        if not isinstance(e, Pcp.ErrorInvalidAssetPath):
            continue
        m = _ARC.search(str(e))
        if not m or not m.group("file").lower().endswith(".mtlx") or \
                not os.path.isfile(m.group("file")):
            continue
        site = getattr(e, "rootSite", None)
        if site is None:
            continue
        item = (str(site.path), m.group("file"),
                _target(m.group("layer"), m.group("path"), m.group("file"), m.group("arc")))
        if item not in out:
            out.append(item)
    return out


def _target(layer_id: str, path: str, file: str, arc: str) -> str:
    """The prim path the arc at ``path`` of layer ``layer_id`` asks for in ``file``."""
    layer = Sdf.Layer.Find(layer_id)
    spec = layer.GetPrimAtPath(path) if layer is not None else None
    if spec is None:
        return "/MaterialX/Materials"
    items = spec.referenceList if arc == "reference" else spec.payloadList
    for it in list(items.GetAddedOrExplicitItems()):
        anchored = Sdf.ComputeAssetPathRelativeToLayer(layer, it.assetPath) if it.assetPath \
            else ""
        if anchored and os.path.realpath(anchored) == os.path.realpath(file):
            return str(it.primPath) if not it.primPath.isEmpty else ""
    return "/MaterialX/Materials"


def compose(stage) -> None:
    """Author, in ``stage``'s session layer, the materials every failed ``.mtlx`` arc would
    compose; records the files read and any warnings in the session layer's
    ``customLayerData`` (:data:`READ_KEY`, :data:`NOTES_KEY`)."""
    session = stage.GetSessionLayer()
    arcs = mtlx_arcs(stage) if session is not None else []
    if not arcs:
        return
    read, notes = [], []
    # the recomposition repeats USD's report of each (still failing) .mtlx arc: dropped, the
    # rest passed on
    with Tf.DiagnosticTrap() as trap:
        with Sdf.ChangeBlock():
            _author(stage, session, arcs, read, notes)
            data = dict(session.customLayerData)
            data[READ_KEY] = list(data.get(READ_KEY, [])) + read
            data[NOTES_KEY] = list(data.get(NOTES_KEY, [])) + notes
            session.customLayerData = data
        said = [d.commentary for d in (*trap.GetErrors(), *trap.GetWarnings())]
        trap.Clear()
    for text in said:
        if not _REPORT.match(" ".join(str(text).split())):
            Tf.Warn(str(text))


_REPORT = re.compile(r"^(?:In <[^>]*>: )?Could not open asset @[^@]*\.mtlx@", re.I)


def _author(stage, session, arcs, read: list, notes: list) -> None:
    for prim_path, file, target in arcs:
        prim = stage.GetPrimAtPath(prim_path)
        if not prim or prim.IsInstanceProxy() or prim.IsInPrototype():
            notes.append(f"{prim_path}\tmaterials of {file} (a MaterialX document) are "
                         "referenced inside an instance, which usdrad cannot add them to; "
                         "using displayColor or the 0.18 fallback")
            continue
        doc = read_document(file)
        if isinstance(doc, str):
            notes.append(f"{prim_path}\t{file} {doc}; its materials are not read: using "
                         "displayColor or the 0.18 fallback")
            continue
        writer = _Writer(session, doc, file, notes)
        if writer.author(Sdf.Path(prim_path), target):
            read.append(f"{prim_path}\t{file}")


def read_arcs(stage) -> set[tuple[str, str]]:
    """(referencing prim, file) of the .mtlx arcs :func:`compose` authored."""
    session = stage.GetSessionLayer()
    data = session.customLayerData if session is not None else {}
    return {tuple(s.split("\t", 1)) for s in data.get(READ_KEY, [])}


def notes(stage) -> list[tuple[str, str]]:
    """(prim, message) of the warnings reading .mtlx documents gave."""
    session = stage.GetSessionLayer()
    data = session.customLayerData if session is not None else {}
    return [tuple(s.split("\t", 1)) for s in data.get(NOTES_KEY, [])]


# ---------------------------------------------------------------------------- authoring

def _node_id(node) -> str:
    nd = node.getNodeDef()
    if nd is not None:
        return nd.getName()
    return f"ND_{node.getCategory()}_{node.getType()}"


def _value(inp):
    """An input's value as a Python/Gf value for its USD type (None: nothing authored)."""
    t = inp.getType()
    if t == "filename":
        s = inp.getResolvedValueString()
        return s or None
    if not inp.getValueString():
        return None
    v = inp.getValue()
    if t in _GF:
        return _GF[t](*[float(x) for x in v.asTuple()])
    if t in ("matrix33", "matrix44"):
        rows = v.asTuple() if hasattr(v, "asTuple") else v
        return (Gf.Matrix3d if t == "matrix33" else Gf.Matrix4d)(*[float(x) for x in rows])
    if t == "float":
        return float(v)
    if t == "integer":
        return int(v)
    if t == "boolean":
        return bool(v)
    if t in ("string",):
        return str(v)
    return None


class _Writer:
    """Authors one document's materials under a prim of the session layer."""

    def __init__(self, layer, doc, file: str, notes: list[str]):
        self.layer, self.doc, self.file, self.notes = layer, doc, file, notes
        self.folder = os.path.dirname(os.path.abspath(file))

    def author(self, prim_path: Sdf.Path, target: str) -> bool:
        materials = {m.getName(): m for m in self.doc.getMaterialNodes()}
        t = target.rstrip("/") or "/MaterialX"
        if t == "/MaterialX":
            where = {n: prim_path.AppendChild("Materials").AppendChild(n) for n in materials}
        elif t == "/MaterialX/Materials":
            where = {n: prim_path.AppendChild(n) for n in materials}
        elif t.startswith("/MaterialX/Materials/") and t.count("/") == 3 and \
                t.rsplit("/", 1)[1] in materials:
            where = {t.rsplit("/", 1)[1]: prim_path}
        else:
            self.notes.append(f"{prim_path}\tthe reference asks for <{target}> of {self.file}; "
                              "usdrad composes </MaterialX>, </MaterialX/Materials> and its "
                              "materials: not read (using displayColor or the 0.18 fallback)")
            return False
        if not materials:
            self.notes.append(f"{prim_path}\t{self.file} holds no surfacematerial")
        for name, path in where.items():
            self._material(materials[name], path)
        return True

    def _prim(self, path: Sdf.Path, type_name: str, define: bool = True):
        spec = Sdf.CreatePrimInLayer(self.layer, path)
        if define:
            spec.specifier = Sdf.SpecifierDef
            spec.typeName = type_name
        return spec

    def _material(self, material, path: Sdf.Path) -> None:
        spec = self._prim(path, "Material")
        out = Sdf.AttributeSpec(spec, "outputs:mtlx:surface", Sdf.ValueTypeNames.Token)
        self.authored = {}
        inp = material.getInput("surfaceshader")
        shader = inp.getConnectedNode() if inp is not None else None
        if shader is None:
            self.notes.append(f"{path}\tmaterial {material.getName()} of {self.file} has no "
                              "surface shader; using displayColor or the 0.18 fallback")
            return
        target = self._node(shader, path, None)
        out.connectionPathList.Prepend(target.AppendProperty("outputs:surface"))

    def _node(self, node, parent: Sdf.Path, graph_path: Sdf.Path | None):
        """Author ``node`` under ``parent`` (once); returns its prim path."""
        path = parent.AppendChild(node.getName())
        if path in self.authored:
            return path
        self.authored[path] = True
        spec = self._prim(path, "Shader")
        sid = Sdf.AttributeSpec(spec, "info:id", Sdf.ValueTypeNames.Token,
                                Sdf.VariabilityUniform)
        sid.default = _node_id(node)
        outputs = node.getOutputs() or []
        otype = node.getType()
        for o in outputs or [None]:
            name = o.getName() if o is not None else "out"
            tname = (o.getType() if o is not None else otype)
            if name == "out" and otype == "surfaceshader":
                name = "surface"
            Sdf.AttributeSpec(spec, f"outputs:{name}", _TYPES.get(tname, Sdf.ValueTypeNames.Token))
        for inp in node.getInputs():
            self._input(spec, inp, parent, graph_path)
        return path

    def _input(self, spec, inp, parent: Sdf.Path, graph_path: Sdf.Path | None) -> None:
        """One input: a value, or a connection to a node, a node graph's output or (inside a
        graph) the graph's interface input."""
        tname = _TYPES.get(inp.getType())
        if tname is None:
            return
        attr = Sdf.AttributeSpec(spec, f"inputs:{inp.getName()}", tname)
        cs = inp.getActiveColorSpace() if inp.getType() in ("filename", "color3", "color4") \
            else ""
        if cs and inp.getType() == "filename":
            attr.colorSpace = cs
        graph, node_name, iface = inp.getNodeGraphString(), inp.getNodeName(), \
            inp.getInterfaceName()
        output = inp.getOutputString()
        if graph:
            ng = self.doc.getNodeGraph(graph)
            if ng is None:
                self.notes.append(f"{spec.path}\t{inp.getName()} names node graph {graph}, "
                                  f"which {self.file} lacks")
                return
            gpath = self._graph(ng, parent if graph_path is None else graph_path.GetParentPath())
            out = output or (ng.getOutputs()[0].getName() if ng.getOutputs() else "out")
            attr.connectionPathList.Prepend(gpath.AppendProperty(f"outputs:{out}"))
            return
        if iface and graph_path is not None:
            attr.connectionPathList.Prepend(graph_path.AppendProperty(f"inputs:{iface}"))
            return
        if node_name:
            scope = self.doc if graph_path is None else self.doc.getNodeGraph(graph_path.name)
            node = scope.getNode(node_name) if scope is not None else None
            if node is None:
                self.notes.append(f"{spec.path}\t{inp.getName()} names node {node_name}, which "
                                  f"{self.file} lacks")
                return
            npath = self._node(node, parent, graph_path)
            out = output or "out"
            if out == "out" and node.getType() == "surfaceshader":
                out = "surface"
            attr.connectionPathList.Prepend(npath.AppendProperty(f"outputs:{out}"))
            return
        v = _value(inp)
        if v is None:
            return
        if inp.getType() == "filename":
            v = Sdf.AssetPath(v if os.path.isabs(v) or "://" in v
                              else os.path.normpath(os.path.join(self.folder, v)))
        attr.default = v

    def _graph(self, ng, parent: Sdf.Path) -> Sdf.Path:
        """Author node graph ``ng`` under ``parent`` (once): its interface inputs, its
        outputs and the nodes they reach."""
        path = parent.AppendChild(ng.getName())
        if path in self.authored:
            return path
        self.authored[path] = True
        spec = self._prim(path, "NodeGraph")
        for inp in ng.getInputs():
            self._input(spec, inp, parent, None)
        for o in ng.getOutputs():
            tname = _TYPES.get(o.getType(), Sdf.ValueTypeNames.Token)
            attr = Sdf.AttributeSpec(spec, f"outputs:{o.getName()}", tname)
            node = ng.getNode(o.getNodeName()) if o.getNodeName() else None
            if node is None:
                continue
            npath = self._node(node, path, path)
            out = o.getOutputString() or "out"
            attr.connectionPathList.Prepend(npath.AppendProperty(f"outputs:{out}"))
        return path
