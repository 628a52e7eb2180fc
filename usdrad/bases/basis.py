"""The basis as a value: what a basis name (``legendre:2``) means, parsed once.

Each kind of basis is a subclass of :class:`Basis` in its own module (``constant``,
``bilinear``, ``legendre``, ``haar``), listed in :data:`usdrad.bases.KINDS`: it reads its
name (:meth:`Basis.read`), says what kind of field it makes (:attr:`interpolation`,
:attr:`elementwise`, :attr:`nodal`, ...) and gives what the methods need of it: its
projector (:meth:`projector`), a chunk's samples reduced for it (:meth:`partial`), for an
element basis its field from element means (:meth:`element_field`), its element-local
functions (:meth:`functions`, :class:`Functions`) and, for particle estimates, its moments
(:meth:`moment_size`, :meth:`moment_terms`, :meth:`from_moments`). Methods receive a
:class:`Basis`, never its name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from .. import mesh
from ..errors import UsdradError


@dataclass
class Functions:
    """A basis' functions on a mesh as element-local degrees of freedom (``--method
    galerkin``'s trial and test space, ``--method shoot``'s particle deposits).

    Attributes
    ----------
    n : int
        Raw degrees of freedom.
    c : (n, n_free) sparse
        Raw to free ones (hanging vertices constrained; the identity elsewhere).
    gram : (n, n) sparse
        The exact Gram matrix ``<phi_i, phi_j>`` (|J|-weighted).
    m : int
        Functions per element.
    moments : (E, m)
        Exact ``int phi_a |J| ds dt`` of each element's functions.
    dofs : callable
        ``dofs(rows, st)``: ids (k, m) int64 and values (k, q, m) of the functions of
        elements ``rows`` (k,) at their reference points ``st`` (k, q, 2).
    of_constant : callable
        ``of_constant(values)``: raw coefficients (n, 3) of a field with ``values`` (E, 3)
        on each element (exact for element bases; each vertex its home element's).
    """

    n: int
    c: sp.csr_matrix
    gram: sp.csr_matrix
    m: int
    moments: np.ndarray
    dofs: Callable
    of_constant: Callable


@dataclass(frozen=True)
class Basis:
    """A basis the radiosity is projected onto.

    Attributes
    ----------
    text : str
        The name as written (``"haar:0.01"``): what the layer records and messages show.
    """

    text: str

    #: The name before any ``:ARG`` (``legendre``).
    name: ClassVar[str] = ""
    #: How ``--basis`` help lists it (``legendre:K (K = 0..3)``) and what it makes.
    syntax: ClassVar[str] = ""
    help: ClassVar[str] = ""
    #: USD interpolation of the values it writes: ``uniform``, ``vertex``, ``faceVarying``.
    interpolation: ClassVar[str] = "uniform"
    #: One value per element, its mean (or a function of the means): element noise targets,
    #: particle sums and pooled rounds apply.
    elementwise: ClassVar[bool] = False
    #: The field is the element means and nothing more (``--adaptive``'s probes estimate it).
    means: ClassVar[bool] = False
    #: Evaluated at the vertices, not projected (no projector).
    nodal: ClassVar[bool] = False
    #: Faces below the element size may pool their samples per face cluster.
    clusters: ClassVar[bool] = False
    #: ``--adaptive`` balances its trees 2:1 (every basis but ``constant``).
    balanced: ClassVar[bool] = True

    @classmethod
    def read(cls, text: str, arg: str | None) -> Basis | None:
        """The basis ``text`` of this kind (``arg``: what follows ``name:``, None without a
        colon); None where this kind takes no such argument (an unknown basis). Raise
        UsdradError where the argument is this kind's but wrong."""
        return cls(text) if arg is None else None

    def __str__(self) -> str:
        return self.text

    @property
    def coarse(self) -> Basis:
        """The basis of a coarse pass looked up from this one (``--method gather``)."""
        return self

    def projector(self, scene, el, vt):
        """A projector of ``el``'s samples onto this basis: ``add(rows, st, w, values)``,
        ``finish() -> Field`` (``vt``: the elements' vertices, for vertex bases)."""
        raise UsdradError(f"basis {self.text!r} is evaluated at the vertices, not projected")

    def partial(self, scene, sub, st, w, values):
        """A chunk's samples (``st`` (e, n, 2), ``w`` (e, n), ``values`` (e, n, 3) of ``sub``)
        reduced to what the projector's ``add_partial`` adds up (far smaller: where chunks
        run elsewhere only this travels), or None where it needs the samples."""
        return None

    def element_field(self, scene, el, values, stderr):
        """The field of element means ``values`` (E, 3) and their errors (E, 3)
        (:attr:`elementwise` bases only)."""
        raise UsdradError(f"basis {self.text!r} is not one value per element")

    def moment_size(self, el, vt) -> int | None:
        """Rows of the moments ``b_i = int phi_i f dA`` a particle estimator adds up
        (``--method shoot``), or None where the basis is not estimated from moments (element
        bases add up their element sums; a basis that gives neither is not shot)."""
        return None

    def moment_terms(self, scene, el, vt, rows, st):
        """Where a hit at reference point ``st`` (h, 2) of element ``rows`` (h,) adds to the
        moments: rows (h, m) into the moments and the functions' values there (h, m)."""
        raise UsdradError(f"basis {self.text!r} is not estimated from moments")

    def from_moments(self, scene, el, vt, per, emission):
        """The field from ``K`` independent estimates ``per`` (K, moment_size, 3) of the
        moments of the reflected radiosity ``B - E``, the emission ``emission`` (E, 3)
        added exactly; its standard error is the spread of the K solutions."""
        raise UsdradError(f"basis {self.text!r} is not estimated from moments")

    def functions(self, scene, el, vt) -> Functions:
        """Its functions on ``el`` (:class:`Functions`); an element basis has one per
        element, the element's indicator."""
        if not self.elementwise:
            raise UsdradError(f"basis {self.text!r} has no element-local functions")
        e = len(el)
        area = mesh.areas(scene, el)

        def dofs(rows, st):
            return rows[:, None], np.ones(st.shape[:-1] + (1,))

        return Functions(e, sp.identity(e, format="csr"), sp.diags(area).tocsr(), 1,
                         area[:, None], dofs, lambda values: values)
