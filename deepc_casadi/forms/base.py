"""The interface every QP form implements (:class:`QPForm`).

A form writes the DeePC problem (:class:`~deepc_casadi.problem.ProblemSpec`, a list of
terms) as ``min ½ zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u`` and knows how to read the
DeePC variables back from a QP solution. Its callers (the controller, ``to_function``,
``sensitivity``, the checks) use only the methods below, never the form's name.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from typing import ClassVar

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..checks import lagrangian_gap
from ..problem import ProblemSpec, QPData

__all__ = ["QPForm", "fill_pattern"]


def fill_pattern(old: sp.csc_matrix, dense: np.ndarray, tol: float = 0.0) -> sp.csc_matrix | None:
    """``dense`` in the sparsity pattern of ``old`` (the same nonzero order), or None when
    ``dense`` has an entry above ``tol`` outside that pattern (the structure changed).

    Parameters
    ----------
    old : scipy.sparse.csc_matrix
        The pattern (explicit zeros kept).
    dense : ndarray
        The new values, of ``old``'s shape.
    tol : float
        Entries of at most this size outside the pattern are taken as zeros.

    Returns
    -------
    scipy.sparse.csc_matrix or None
    """
    rows = old.indices
    cols = np.repeat(np.arange(old.shape[1]), np.diff(old.indptr))
    outside = np.abs(dense).copy()
    outside[rows, cols] = 0.0
    if outside.size and outside.max() > tol:
        return None
    return sp.csc_matrix((dense[rows, cols], rows.copy(), old.indptr.copy()), shape=old.shape)


class QPForm(ABC):
    """A DeePC problem in the solver-ready QP form of this library.

    Subclasses implement :meth:`build` (symbolic, from the problem description) and the
    readers of a solution; constructing one builds the QP data.

    Parameters
    ----------
    spec : ProblemSpec
        The problem.

    Attributes
    ----------
    spec : ProblemSpec
        The problem the form was built from.
    n : int
        Number of QP variables ``z``.
    P, A, C : scipy.sparse.csc_matrix
        Hessian (constant nonzeros filled in; the ``P_var`` ones are overwritten per step),
        equality and inequality matrices (constant).
    P_var : ndarray of int
        Indices into ``P.data`` of the nonzeros that depend on the parameters.
    data_fn, eval_fn : casadi.Function
        ``p -> [P.data[P_var]; q; b; l; u]``: SX (symbolic use) and as evaluated per step.
    out_slices : dict of str to slice
        Position of ``"P"``, ``"q"``, ``"b"``, ``"l"``, ``"u"`` in the output of ``data_fn``.
    z_slices : dict of str to slice
        Named blocks of ``z``.
    extra : dict
        Form-specific data (e.g. the basis ``V``, the ``g`` rows), read by the C export.
    """

    #: identifier of the form (kept for the C export's templates)
    kind: ClassVar[str]
    #: how the controller's repr names the form
    label: ClassVar[str]
    #: one paragraph for docs and the README of an export
    description: ClassVar[str]
    #: the ``reg_g`` values this form solves (the registry's key)
    reg_g: ClassVar[tuple[str, ...]]

    @classmethod
    def supports(cls, spec: ProblemSpec) -> bool:
        """Whether this form writes every term of ``spec`` (the registry's choice, first
        match wins; :func:`deepc_casadi.forms.form_for`). By default: its ``reg_g`` on a
        problem without the general terms.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        bool
        """
        return spec.reg_g in cls.reg_g and spec.is_basic()

    def __init__(self, spec: ProblemSpec) -> None:
        self.spec = spec
        self.z_slices: dict[str, slice] = {}
        self.extra: dict = {}
        data = self.build(spec)
        self.n: int = data.n
        self.P: sp.csc_matrix = data.P
        self.A: sp.csc_matrix = data.A
        self.C: sp.csc_matrix = data.C
        self.P_var: np.ndarray = data.P_var
        self.data_fn: ca.Function = data.data_fn
        self.eval_fn: ca.Function = data.eval_fn
        self.out_slices: dict[str, slice] = data.out_slices
        # one product M g gives the past-window residuals, the plans and the cost terms
        self.M = np.ascontiguousarray(np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf]))

    #: the QP data of a form refreshed numerically (:meth:`refresh`) as ``(d0, J)``, the
    #: evaluated vector being ``d0 + J p``; None: evaluate :attr:`eval_fn`
    affine_data: tuple[np.ndarray, np.ndarray] | None = None
    #: ``(fn, s)`` of a form refreshed by a rescaling only: the data are ``s * fn(p)`` with
    #: ``fn`` the ``eval_fn`` of the form first built (its compiled code stays valid)
    scaled_data: tuple[ca.Function, np.ndarray] | None = None

    def refresh(self, spec: ProblemSpec) -> QPForm:
        """This form on new data of the same sizes (``spec``: the new Hankel blocks, every
        other field as in :attr:`spec`), without code generation (``DeePC.update_data``).

        The default builds the form again symbolically; the fast forms override it with a
        numeric update of their constant matrices and an affine or rescaled data map
        (:attr:`affine_data`, :attr:`scaled_data`), falling back to this default when the
        structure (a rank, a sparsity pattern) changed.

        Parameters
        ----------
        spec : ProblemSpec
            The problem on the new data.

        Returns
        -------
        QPForm
            A new form; ``self`` is not changed.
        """
        return type(self)(spec)

    def warm_map(self, old: QPForm):
        """``z_old -> z``: a solution of ``old`` (the form before :meth:`refresh`) in this
        form's variables, for the backends' warm start after ``DeePC.update_data``; None: no
        such map (the warm start is dropped).

        The default keeps the variables as they are when the sizes agree (a first guess:
        the rows keep their meaning, and every answer is checked as any); forms whose
        variables change meaning with the data override it.

        Parameters
        ----------
        old : QPForm
            The form on the previous data.

        Returns
        -------
        callable or None
            ``f(z_old) -> z`` (ndarray ``(n,)`` to ndarray ``(n,)``).
        """
        if (old.n, old.n_eq, old.n_in) != (self.n, self.n_eq, self.n_in):
            return None
        return np.copy

    @property
    def eval_fn(self) -> ca.Function:
        """``p -> [P.data[P_var]; q; b; l; u]`` as evaluated per step (a refreshed form's is
        made on first use: the step evaluates :attr:`affine_data` or :attr:`scaled_data`)."""
        fn = self.__dict__.get("_eval_fn")
        if fn is None:
            fn = self.__dict__["_eval_fn"] = self._data_function()
        return fn

    @eval_fn.setter
    def eval_fn(self, fn: ca.Function | None) -> None:
        self.__dict__["_eval_fn"] = fn

    @property
    def data_fn(self) -> ca.Function:
        """The data map for symbolic use (the built form's SX function; a refreshed form's
        :attr:`eval_fn`)."""
        fn = self.__dict__.get("_data_fn")
        return self.eval_fn if fn is None else fn

    @data_fn.setter
    def data_fn(self, fn: ca.Function | None) -> None:
        self.__dict__["_data_fn"] = fn

    def _data_function(self) -> ca.Function:
        """The CasADi function of a refreshed form's :attr:`affine_data`/:attr:`scaled_data`."""
        if self.affine_data is not None:
            d0, J = self.affine_data
            p = ca.MX.sym("p", J.shape[1])
            out = ca.densify(ca.DM(d0) + ca.mtimes(ca.DM(sp.csc_matrix(J)), p))
        else:
            base, s = self.scaled_data
            p = ca.MX.sym("p", base.numel_in(0))
            out = ca.DM(s) * base(p)
        return ca.Function("deepc_qp_data", [p], [out], ["p"], ["data"])

    def _with_numbers(self, spec: ProblemSpec, P, A, C, eval_fn, M=None, **extra) -> QPForm:
        """A shallow copy of this form with new constant matrices and data map (None: made
        on first use from :attr:`affine_data` or :attr:`scaled_data`); ``M`` the stacked
        ``[Up; Yp; Uf; Yf]`` when already at hand."""
        new = copy.copy(self)
        new.spec, new.P, new.A, new.C = spec, P, A, C
        new.eval_fn, new.data_fn = eval_fn, None
        new.extra = {**self.extra, **extra}
        if M is None:
            M = np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf])
        new.M = np.ascontiguousarray(M)
        return new

    @property
    def n_eq(self) -> int:
        """Number of equality rows (of ``A``)."""
        return self.A.shape[0]

    @property
    def n_in(self) -> int:
        """Number of inequality rows (of ``C``)."""
        return self.C.shape[0]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={self.n}, n_eq={self.n_eq}, n_in={self.n_in})"

    @abstractmethod
    def build(self, spec: ProblemSpec) -> QPData:
        """Write every term of ``spec`` in this form; set ``z_slices`` and ``extra``.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        QPData
            From :func:`deepc_casadi.problem.qp_data`.
        """

    @abstractmethod
    def recover(self, x: np.ndarray, w: np.ndarray, params: np.ndarray, sl: dict):
        """The DeePC variables of a QP solution.

        Parameters
        ----------
        x : ndarray, shape (n,)
            Primal solution ``z``.
        w : ndarray, shape (n_in,)
            Multipliers of the inequality rows (positive at an active upper bound).
        params : ndarray, shape (n_params,)
            The parameter vector the QP data were evaluated at.
        sl : dict
            Its slices (:meth:`ProblemSpec.param_slices`).

        Returns
        -------
        Mg : ndarray
            ``[Up; Yp; Uf; Yf] g`` (the plans are its last two blocks).
        g : ndarray, shape (Nc,)
        sigma : ndarray, shape (p·T_ini,)
            Time-major slack on ``y_ini``.
        """

    def optimality_gap(self, checker, point) -> float:
        """The relative optimality gap of a checked answer (a certificate of this form); by
        default the Lagrangian gap (:func:`deepc_casadi.checks.lagrangian_gap`), valid for
        any convex QP form.

        Parameters
        ----------
        checker : deepc_casadi.checks.AnswerChecker
            The controller's checker.
        point : deepc_casadi.checks.KKTPoint
            The answer and its residuals.

        Returns
        -------
        float
        """
        return lagrangian_gap(checker, point)

    @abstractmethod
    def g_sensitivity(self, dx: np.ndarray, dw: np.ndarray) -> np.ndarray:
        """``∂g`` from the derivatives of the KKT solution (the sensitivity map).

        Parameters
        ----------
        dx : ndarray, shape (n, k)
            Derivatives of ``z``.
        dw : ndarray, shape (n_in, k)
            Derivatives of the row multipliers.

        Returns
        -------
        ndarray, shape (Nc, k)
        """

    @abstractmethod
    def g_symbolic(self, x: ca.MX, lam_rows: ca.MX) -> ca.MX:
        """``g`` as an expression of a ``casadi.conic`` solution.

        Parameters
        ----------
        x : casadi.MX
            The primal solution.
        lam_rows : casadi.MX
            The multipliers of the rows of ``C`` (CasADi's ``lam_a`` after the equality
            rows; its Lagrangian ``f + lam_aᵀ(Kx)`` has the library's sign).

        Returns
        -------
        casadi.MX
            ``(Nc, 1)``.
        """

    @abstractmethod
    def plan_matrix(self) -> tuple[np.ndarray, str]:
        """The planned inputs as one product: ``u_plan = M v`` (for the C export).

        Returns
        -------
        M : ndarray, shape (m·N, ·)
            Dense matrix.
        reads : {"z", "w"}
            Whether ``v`` is the primal solution or the row multipliers (their first
            columns of ``M``).
        """

    def farkas_candidate(self, x: np.ndarray):
        """A Farkas certificate's candidate from the ray ``x`` of an unbounded QP, or None.

        A dual form whose QP is unbounded points along a ray whose multipliers of the
        ``u_ini`` and bound rows prove the window infeasible
        (:mod:`deepc_casadi.infeasibility`); a primal form has none (None, the default).

        Parameters
        ----------
        x : ndarray, shape (n,)
            The solver's last iterate along the ray.

        Returns
        -------
        tuple of ndarray or None
            ``(y, z)``: multipliers of ``Up g = u_ini`` and of the finite bounds (upper
            then lower, u then y, as :class:`~deepc_casadi.infeasibility.FarkasCertifier`).
        """
        return None

    def active_set_of(self, g: np.ndarray, sigma: np.ndarray, Mg: np.ndarray, lo, hi):
        """The rows of ``C`` active at the QP point of a DeePC point ``(g, σ)``, or None.

        A guess for the active-set polish (:mod:`deepc_casadi.tiny`): ``(up, dn)`` boolean
        masks as :meth:`deepc_casadi.polish.ActiveSetPolisher.active_sets`. None (the
        default): the form has no such map.

        Parameters
        ----------
        g, sigma : ndarray
            The DeePC point.
        Mg : ndarray
            ``[Up; Yp; Uf; Yf] g``.
        lo, hi : ndarray
            The step's row bounds.

        Returns
        -------
        tuple of ndarray or None
        """
        return None

    def solver_options(self, solver: str, given: dict | None) -> dict | None:
        """The options of the backend ``solver`` on this form: ``given`` (the user's
        ``solver_options``, None for the fallback) over the form's own; the default has none.

        Parameters
        ----------
        solver : str
            The backend's name.
        given : dict or None
            The user's options.

        Returns
        -------
        dict or None
        """
        return given

    def screen_rows(self) -> np.ndarray | None:
        """Rows of ``C`` that are mostly inactive (for the row screening), or None.

        Returns
        -------
        ndarray of int or None
        """
        return None

    def check_conic(self, solver: str, differentiable: bool, what: str) -> None:
        """Refuse a ``casadi.conic`` plugin that does not work on this form.

        Parameters
        ----------
        solver : str
            The plugin name.
        differentiable : bool
            Whether derivatives are asked for.
        what : str
            The caller, named in the message.

        Raises
        ------
        ValueError
            When the combination is known to fail.
        """
        return None

    # -- what the C export (deepc_casadi.export) asks of a form

    #: stem of this form's README paragraphs among the export templates
    #: (``qp_data/form_<stem>.md.in``, ``controller/plan_<stem>.md.in``); None: the README
    #: states :attr:`description`
    export_template: ClassVar[str | None] = None

    def export_fields(self) -> dict[str, object]:
        """Values of this form's README paragraphs beyond the export's common ones.

        Returns
        -------
        dict of str to object
            Template field -> value (the export supplies ``name``, ``n``, ``n_eq``,
            ``n_in``, ``Nc`` and ``n_plan``).
        """
        return {}

    def export_macros(self) -> dict[str, int]:
        """The form's macros in ``<name>_structure.h`` (without the name's prefix).

        Returns
        -------
        dict of str to int
            ``FORM_REDUCED``: 1 when the plan is read from the reduced primal's ``β``.
        """
        return {"FORM_REDUCED": 0}

    def check_export(self, solver: str) -> None:
        """Refuse an exported solver (``export_c(solver=...)``) that fails on this form.

        Parameters
        ----------
        solver : str
            The conic plugin of the export.

        Raises
        ------
        ValueError
            When the combination is known to fail.
        """
        return None

    def export_options(self, solver: str) -> dict | None:
        """Options of the exported solve that this form needs, or None for the export's own.

        Parameters
        ----------
        solver : str
            The conic plugin of the export.

        Returns
        -------
        dict or None
            ``{plugin: {option: value}}`` merged over the library's defaults.
        """
        return None
