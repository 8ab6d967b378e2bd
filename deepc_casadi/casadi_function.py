"""The DeePC controller as one ``casadi.Function`` built on CasADi's own QP interface.

:func:`to_function` (and its thin wrapper :meth:`DeePC.to_function`) turns a built controller
into ``casadi.Function("deepc", [u_ini, y_ini, y_ref, lambda_g], [u_plan, y_plan])``. Inside,
the QP data function of the controller (``form.eval_fn``, a CasADi Function) is called on
the MX inputs, the Hessian is assembled with the constant sparsity of ``form.P`` (constant
nonzeros plus the parameter-dependent ones), the constraint matrix ``[A; C]`` is constant, and
the QP is solved by ``casadi.conic``. The result can be used anywhere in a CasADi graph:
``map``, ``mapaccum`` closed loops, and derivatives (``ca.jacobian``, ``ca.gradient``) where
the QP solver supports them.

Derivatives through ``conic`` (CasADi >= 3.8) are exact with ``daqp``, ``osqp``, ``qrqp`` and
``qpoases``, but wrong with ``proxqp``, ``piqp`` and ``ipqp``: those return small nonzero
multipliers for inactive constraints and CasADi treats every nonzero multiplier as an active
constraint (docs/solver_notes.md). Those solvers are
refused by default; ``differentiable=False`` builds the function with every derivative
disabled, so a derivative request fails instead of returning wrong numbers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .controller import DeePC

__all__ = [
    "to_function",
    "default_solver",
    "DEFAULT_ORDER",
    "conic_qp",
    "DIFFERENTIABLE_SOLVERS",
    "NON_DIFFERENTIABLE_SOLVERS",
]

DIFFERENTIABLE_SOLVERS = ("daqp", "osqp", "qrqp", "qpoases")
"""Conic plugins whose AD through ``conic`` matches finite differences (docs/solver_notes.md)."""
NON_DIFFERENTIABLE_SOLVERS = ("proxqp", "piqp", "ipqp")
"""Conic plugins whose AD is wrong (nonzero multipliers on inactive constraints)."""

_REFERENCE = ("constant", "trajectory")


def _check_conic_plugin(solver: str, what: str = "to_function") -> str:
    """Refuse a ``conic`` plugin CasADi cannot load, before CasADi tries to.

    ``casadi.conic`` on an unknown name prints a multi-line loader trace (every ``.so`` path
    it tried) and raises ``RuntimeError: Plugin '...' is not found``; this says which of the
    plugins this library was tested with are installed instead.

    Parameters
    ----------
    solver : str
        Name of a CasADi ``conic`` plugin (lower case, e.g. ``"qpoases"``).
    what : str
        The caller, named in the message.

    Returns
    -------
    str
        ``solver``, unchanged.

    Raises
    ------
    TypeError
        If ``solver`` is not a string.
    ValueError
        If ``casadi.has_conic(solver)`` is False; the message lists the tested plugins that
        this CasADi build has, and a close match of the name if there is one.
    """
    if not isinstance(solver, str):
        raise TypeError(f"solver must be the name of a casadi conic plugin, got {solver!r}")
    if ca.has_conic(solver):
        return solver
    import difflib

    tested = DIFFERENTIABLE_SOLVERS + NON_DIFFERENTIABLE_SOLVERS
    # has_conic is quiet for these (unlike cplex/gurobi, which print a loader warning)
    ok = [s for s in tested if ca.has_conic(s)]
    close = difflib.get_close_matches(solver.lower(), ok, n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else "."
    diff = [s for s in ok if s in DIFFERENTIABLE_SOLVERS]
    nondiff = [s for s in ok if s in NON_DIFFERENTIABLE_SOLVERS]
    raise ValueError(
        f"{what}(solver={solver!r}): CasADi {ca.__version__} has no conic plugin of that name"
        f"{hint} Installed and tested here: {', '.join(diff) or 'none'} (differentiable)"
        + (f", {', '.join(nondiff)} (differentiable=False only)" if nondiff else "")
        + ". Plugin names are lower case; casadi.has_conic(name) tells whether another "
        "plugin is available."
    )


#: qpOASES's limit of working-set changes per solve in :func:`to_function`
QPOASES_NWSR = 100_000


def _default_options(solver: str, singular_hessian: bool) -> dict:
    """Quiet, tight options for the conic plugin ``solver``."""
    opts: dict = {"print_time": False, "error_on_fail": True}
    if solver == "daqp":
        opts["daqp"] = {"primal_tol": 1e-10, "dual_tol": 1e-12}
        if singular_hessian:
            # ℓ1 slacks have no curvature: DAQP needs proximal-point iterations, whose fixed
            # point is the exact solution. eta_prox = 1e-12 is below what they reach in double
            # precision (DAQP stops at its iteration limit, which error_on_fail turns into an
            # error); 1e-10 converges, plans within 1e-9 of DeePC.solve
            opts["daqp"].update({"eps_prox": 1e-2, "eta_prox": 1e-10})
    elif solver == "osqp":
        # tight tolerances and polishing give the exact active set that derivatives need
        opts["osqp"] = {
            "eps_abs": 1e-10,
            "eps_rel": 1e-10,
            "max_iter": 200000,
            "polishing": True,
            "verbose": False,
        }
    elif solver == "qrqp":
        opts.update({"print_iter": False, "print_header": False, "print_info": False})
    elif solver == "qpoases":
        # its default limit, 5·(variables + rows) working-set changes, ended the ℓ1 dual
        # with a u_ini slack unsolved ("maximum number of working set recalculations")
        opts.update({"printLevel": "none", "nWSR": QPOASES_NWSR})
    elif solver == "proxqp":
        opts["proxqp"] = {"eps_abs": 1e-9, "verbose": False}
    elif solver == "piqp":
        opts["piqp"] = {"verbose": False}
    return opts


def _merge(base: dict, extra: dict | None) -> dict:
    out = dict(base)
    for k, v in (extra or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def _refuse(ctrl: DeePC, solver: str, reference: str, differentiable: bool) -> None:
    """The combinations :func:`to_function` cannot support, refused with a reason."""
    if reference not in _REFERENCE:
        raise ValueError(f"reference must be one of {_REFERENCE}, got {reference!r}")
    _check_conic_plugin(solver)
    if differentiable and solver in NON_DIFFERENTIABLE_SOLVERS:
        raise ValueError(
            f"to_function(solver={solver!r}) would not be differentiable: CasADi's derivatives "
            f"through conic are wrong with {', '.join(NON_DIFFERENTIABLE_SOLVERS)} (these "
            "solvers return small nonzero multipliers for inactive constraints and CasADi "
            "treats every nonzero multiplier as active). Use one of "
            f"{', '.join(DIFFERENTIABLE_SOLVERS)}, or pass differentiable=False to get a "
            "function whose derivatives are disabled."
        )
    ctrl.form.check_conic(solver, differentiable, "to_function")
    if solver == "qrqp" and _has_l1(ctrl.spec):
        raise ValueError(
            "to_function(solver='qrqp') is refused for problems with an l1 term (reg_g or "
            "reg_y = 'l1'): qrqp returned wrong plans on them while reporting success "
            "(docs/solver_notes.md). Use solver='qpoases' or 'daqp'."
        )


def _has_l1(spec) -> bool:
    """Whether the problem has an ℓ1 term (regularizer, slack or soft bound)."""
    soft = spec.y_bounds == "soft" or (spec.lambda_u is not None and spec.reg_u == "l1")
    return "l1" in (spec.reg_g, spec.reg_y) or soft


#: the plugins :func:`to_function` tries, in order, when no solver is given
DEFAULT_ORDER = ("daqp", "qpoases", "osqp", "qrqp", "proxqp", "piqp")


def default_solver(ctrl: DeePC, differentiable: bool = True) -> str:
    """The first plugin of :data:`DEFAULT_ORDER` that is installed and supports the form.

    Parameters
    ----------
    ctrl : DeePC
        A built controller.
    differentiable : bool
        Whether derivatives are asked for.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        When none does.
    """
    for solver in DEFAULT_ORDER:
        try:
            _refuse(ctrl, solver, "constant", differentiable)
        except ValueError:
            continue
        return solver
    raise ValueError(f"to_function: none of {DEFAULT_ORDER} supports this controller's QP")


def _inputs(ctrl: DeePC, reference: str, inputs: str):
    """The Function's inputs ``[(name, MX)]`` and the parameter vector built from them."""
    spec = ctrl.spec
    m, p, Ti, N = spec.m, spec.p, spec.T_ini, spec.N
    const = reference == "constant"

    def vec_time_major(X: ca.MX) -> ca.MX:  # row-major flatten of a (time, channels) matrix
        return ca.vec(X.T)

    def ref(nm: str, c: int) -> tuple[ca.MX, ca.MX]:
        r = ca.MX.sym(nm, c, 1) if const else ca.MX.sym(nm, N, c)
        return r, ca.repmat(r, N, 1) if const else vec_time_major(r)

    u_ini, y_ini = ca.MX.sym("u_ini", Ti, m), ca.MX.sym("y_ini", Ti, p)
    y_ref, y_ref_vec = ref("y_ref", p)
    lam_g = ca.MX.sym("lambda_g")
    ins = [("u_ini", u_ini), ("y_ini", y_ini), ("y_ref", y_ref), ("lambda_g", lam_g)]
    u_ref_vec, lam_y = ca.DM.zeros(m * N), ca.DM(1.0 if ctrl.lambda_y is None else ctrl.lambda_y)
    tail = []
    if inputs == "all":
        u_ref, u_ref_vec = ref("u_ref", m)
        ins.append(("u_ref", u_ref))
        if ctrl.lambda_y is not None:
            lam_y = ca.MX.sym("lambda_y")
            ins.append(("lambda_y", lam_y))
        if spec.bound_params:
            for nm, c in (("u_min", m), ("u_max", m), ("y_min", p), ("y_max", p)):
                b = ca.MX.sym(nm, N, c)
                ins.append((nm, b))
                tail.append(vec_time_major(b))
        if spec.n_extra:
            e = ca.MX.sym("params", spec.n_extra)
            ins.append(("params", e))
            tail.append(e)
    elif spec.bound_params or spec.n_extra:  # their defaults, frozen
        lo_u, hi_u, lo_y, hi_y = spec.stacked_bounds()
        tail = [ca.DM(v) for v in (lo_u, hi_u, lo_y, hi_y)] if spec.bound_params else []
        tail += [ca.DM(spec.extra.defaults)] if spec.n_extra else []
    par = ca.vertcat(
        vec_time_major(u_ini), vec_time_major(y_ini), y_ref_vec, u_ref_vec, lam_g, lam_y, *tail
    )
    return ins, par


def to_function(
    ctrl: DeePC,
    solver: str | None = None,
    *,
    reference: str = "constant",
    differentiable: bool = True,
    solver_options: dict | None = None,
    name: str = "deepc",
    inputs: str | None = None,
    data: str = "frozen",
) -> ca.Function:
    """The controller ``ctrl`` as a ``casadi.Function`` solving its QP with ``casadi.conic``.

    Parameters
    ----------
    ctrl : DeePC
        A built controller; its weights, bounds, ``reg_g``, ``reg_y`` and ``lambda_y`` are
        frozen into the function, and its data unless ``data="inputs"``. ``u_ref`` is fixed
        to 0.
    solver : str, optional
        A CasADi ``conic`` plugin: ``"daqp"``, ``"osqp"``, ``"qrqp"``, ``"qpoases"`` (all
        differentiable), or ``"proxqp"``, ``"piqp"``, ``"ipqp"`` (only with
        ``differentiable=False``). None (default): the first of :data:`DEFAULT_ORDER` that
        supports the form (:func:`default_solver`; ``"qpoases"`` on the ℓ1 dual).
    reference : {"constant", "trajectory"}
        ``"constant"``: ``y_ref`` is one ``(p, 1)`` output held over the horizon;
        ``"trajectory"``: ``y_ref`` is ``(N, p)``, one row per step of the horizon.
    differentiable : bool
        True (default) refuses the solvers whose derivatives CasADi computes wrongly. False
        accepts every solver and disables all derivatives of the function (a derivative
        request then raises instead of returning wrong values).
    solver_options : dict, optional
        Merged into the defaults (one level deep, e.g. ``{"daqp": {"iter_limit": 500}}``).
    name : str
        Name of the returned Function.
    inputs : {"basic", "all"}, optional
        ``"basic"``: ``(u_ini, y_ini, y_ref, lambda_g)``, everything else frozen (``u_ref =
        0``, the controller's ``lambda_y`` and bounds). ``"all"``: also ``u_ref`` (shaped
        like ``y_ref``), ``lambda_y`` (``(1, 1)``; absent with a hard past window), the
        bounds ``u_min``, ``u_max`` ``(N, m)`` and ``y_min``, ``y_max`` ``(N, p)`` when they
        are parameters (entries on sides without rows are not read) and ``params``
        ``(n, 1)`` (the user terms' parameters flattened row-major in declaration order).
        None (default): ``"all"`` on a problem with general terms, else ``"basic"``.
    data : {"frozen", "inputs"}
        ``"frozen"`` (default): the data are constants of the Function; after
        :meth:`DeePC.update_data` it still solves on the data it was made with (make it
        again for the new ones). ``"inputs"``: two more inputs, ``u_data (T, m)`` and
        ``y_data (T, p)`` (the controller's data length), the Hankel blocks built from them
        inside and the QP written in ``g`` (:mod:`deepc_casadi.data_function`); offered for
        ``reg_g = "l2"`` on the basic problem with raw data, refused otherwise (ValueError
        naming ``data``). Its inputs are checked for shape by CasADi, not for persistency
        of excitation.

    Returns
    -------
    casadi.Function
        ``name(u_ini, y_ini, y_ref, lambda_g) -> (u_plan, y_plan)`` with ``u_ini (T_ini, m)``,
        ``y_ini (T_ini, p)``, ``y_ref (p, 1)`` or ``(N, p)``, ``lambda_g (1, 1)``,
        ``u_plan (N, m)``, ``y_plan (N, p)``; rows are time steps (the library's time-major
        convention), flattened row by row inside. The plan is ``Uf g`` and ``Yf g`` of the QP
        solution (not clipped: with exact solvers it satisfies the bounds to solver
        tolerance). A solve that the solver reports as failed raises (CasADi's
        ``error_on_fail``). Only the solver's own status is checked here, not residuals:
        :meth:`DeePC.solve` does the full checks.

    Raises
    ------
    TypeError
        If ``solver`` is not a string.
    ValueError
        An unknown ``reference``, a ``solver`` that is no installed conic plugin (checked with
        ``casadi.has_conic`` before CasADi loads anything; the message lists the installed
        ones), a solver in ``NON_DIFFERENTIABLE_SOLVERS`` with
        ``differentiable=True``, ``"osqp"`` with ``differentiable=True`` on the ℓ1 dual, or
        a solver refused for the form (``"daqp"`` on the ℓ1 dual, ``"qrqp"`` with an ℓ1
        term).
    """
    inputs = _check_inputs(ctrl, inputs, data)
    if data == "inputs":
        return _with_data_inputs(
            ctrl, solver, reference, differentiable, solver_options, name, inputs
        )
    if solver is None:
        solver = default_solver(ctrl, differentiable)
    _refuse(ctrl, solver, reference, differentiable)
    form, spec = ctrl.form, ctrl.spec
    m, p, N = spec.m, spec.p, spec.N
    ins, par = _inputs(ctrl, reference, inputs)
    qp = conic_qp(ctrl, par, solver, solver_options, name)
    sol, n_eq = qp["sol"], form.n_eq

    g = form.g_symbolic(sol["x"], sol["lam_a"][n_eq:])
    u_plan = ca.reshape(ca.mtimes(ca.DM(spec.Uf), g), m, N).T
    y_plan = ca.reshape(ca.mtimes(ca.DM(spec.Yf), g), p, N).T
    names, syms = [nm for nm, _ in ins], [v for _, v in ins]
    return ca.Function(
        name, syms, [u_plan, y_plan], names, ["u_plan", "y_plan"], _fopts(differentiable)
    )


def _check_inputs(ctrl: DeePC, inputs: str | None, data: str) -> str:
    """``inputs`` checked (None: its default for the problem) and ``data`` checked."""
    if inputs is None:
        inputs = "basic" if ctrl.spec.is_basic() else "all"
    if inputs in ("data", "u_data", "y_data"):
        raise ValueError(
            f"to_function(inputs={inputs!r}): the data are not among the window inputs; "
            "pass data='inputs' for a Function that takes u_data and y_data (reg_g='l2'), "
            "or make the Function again after update_data() (data frozen)"
        )
    if inputs not in ("basic", "all"):
        raise ValueError(f"inputs must be 'basic' or 'all', got {inputs!r}")
    if data not in ("frozen", "inputs"):
        raise ValueError(f"data must be 'frozen' or 'inputs', got {data!r}")
    return inputs


def _fopts(differentiable: bool) -> dict:
    """The Function's options: every derivative disabled unless ``differentiable``."""
    if differentiable:
        return {}
    return {k: False for k in ("enable_forward", "enable_reverse", "enable_jacobian", "enable_fd")}


def _with_data_inputs(ctrl, solver, reference, differentiable, solver_options, name, inputs):
    """``to_function(data="inputs")``: :func:`deepc_casadi.data_function.data_function`."""
    from .data_function import check_data_inputs, data_function

    check_data_inputs(ctrl)
    if solver is None:
        solver = next(
            (s for s in DEFAULT_ORDER if ca.has_conic(s) and (
                not differentiable or s not in NON_DIFFERENTIABLE_SOLVERS)
            ),
            None,
        )  # fmt: skip
        if solver is None:
            raise ValueError(f"to_function(data='inputs'): none of {DEFAULT_ORDER} is installed")
    if reference not in _REFERENCE:
        raise ValueError(f"reference must be one of {_REFERENCE}, got {reference!r}")
    _check_conic_plugin(solver)
    if differentiable and solver in NON_DIFFERENTIABLE_SOLVERS:
        raise ValueError(
            f"to_function(solver={solver!r}, data='inputs') would not be differentiable (see "
            f"to_function); use one of {', '.join(DIFFERENTIABLE_SOLVERS)} or "
            "differentiable=False"
        )
    if solver == "qrqp" and ctrl.spec.reg_y == "l1":
        raise ValueError("to_function(solver='qrqp') is refused with reg_y='l1' (see to_function)")
    ins, par = _inputs(ctrl, reference, inputs)
    sl = ctrl.spec.param_slices()
    blocks = {k: par[sl[k]] for k in ("u_ini", "y_ini", "y_ref", "u_ref", "lambda_g", "lambda_y")}
    opts = _merge(_default_options(solver, ctrl.spec.reg_y == "l1"), solver_options)
    fn = data_function(ctrl, ins, blocks, solver, opts, name)
    if differentiable:
        return fn
    return ca.Function(
        name, fn.mx_in(), fn.call(fn.mx_in()), fn.name_in(), fn.name_out(), _fopts(False)
    )


def conic_qp(
    ctrl: DeePC,
    par: ca.MX,
    solver: str,
    solver_options: dict | None = None,
    name: str = "deepc",
) -> dict:
    """The controller's QP at the symbolic parameters ``par``, solved by ``casadi.conic``.

    Shared by :func:`to_function` and the C export (:mod:`deepc_casadi.export`). No solver
    restriction is applied here; callers refuse the combinations they cannot support.

    Parameters
    ----------
    ctrl : DeePC
        A built controller.
    par : casadi.MX
        The full parameter vector ``(n_params, 1)``, layout of ``ProblemSpec.param_slices``.
    solver : str
        A ``conic`` plugin name.
    solver_options : dict, optional
        Merged one level deep into :func:`_default_options`.
    name : str
        Prefix of the conic instance (``<name>_qp``).

    Returns
    -------
    dict
        ``sol`` (the conic outputs ``x``, ``lam_a``, ...), the QP ``H`` (MX with ``P``'s
        sparsity), ``q``, ``K = [A; C]`` (constant DM), ``lba = [b; l]``, ``uba = [b; u]``
        and ``b``, ``l``, ``u``.
    """
    form, spec = ctrl.form, ctrl.spec
    data = form.eval_fn(par)
    s = form.out_slices
    q, b, lo, hi = (data[s[k]] for k in ("q", "b", "l", "u"))

    # Hessian with P's (constant) sparsity: constant nonzeros + the parameter-dependent ones
    P = form.P
    H_sp = ca.Sparsity(
        P.shape[0], P.shape[1], P.indptr.astype(int).tolist(), P.indices.astype(int).tolist()
    )
    nnz = P.nnz
    base = np.array(P.data, dtype=float)
    var = np.asarray(form.P_var, dtype=int)
    if var.size:
        base[var] = 0.0
        E = ca.DM(
            ca.Sparsity.triplet(nnz, var.size, var.tolist(), list(range(var.size))),
            np.ones(var.size),
        )
        nz = ca.DM(base) + ca.mtimes(E, data[s["P"]])
    else:
        nz = ca.MX(ca.DM(base))
    H = ca.MX(H_sp, nz)

    K = ca.DM(ca.vertcat(_to_dm(form.A), _to_dm(form.C)))
    lba = ca.vertcat(b, lo)
    uba = ca.vertcat(b, hi)

    _check_conic_plugin(solver, "conic_qp")
    opts = _merge(
        _default_options(solver, spec.reg_y == "l1" or not spec.is_basic()), solver_options
    )
    S = ca.conic(f"{name}_qp", solver, {"h": H_sp, "a": K.sparsity()}, opts)
    sol = S(h=H, g=q, a=K, lba=lba, uba=uba)
    return {"sol": sol, "H": H, "q": q, "K": K, "lba": lba, "uba": uba, "b": b, "l": lo, "u": hi}


def _to_dm(M) -> ca.DM:
    """A scipy CSC matrix as a sparse DM with the same pattern (explicit zeros kept)."""
    M = M.tocsc()
    sp_ = ca.Sparsity(
        M.shape[0], M.shape[1], M.indptr.astype(int).tolist(), M.indices.astype(int).tolist()
    )
    return ca.DM(sp_, np.asarray(M.data, dtype=float))
