"""Export of a built DeePC problem as standalone C (DESIGN §5.5).

:func:`export_c` writes, into one directory,

* ``<name>_data.c`` / ``<name>_data.h`` — CasADi-generated C of ``p -> [P(p) varying nonzeros;
  q(p); b(p); l(p); u(p)]`` (the function ``form.eval_fn``, renamed ``<name>_data``: for
  large affine data a product with a constant sparse Jacobian, else straight-line code);
* ``<name>_structure.h`` — the constant structure as C arrays (CSC patterns and values of
  ``P``, ``A``, ``C``, the positions of the varying nonzeros of ``P``, the sizes, the output
  layout) and two ``static inline`` helpers: ``<name>_fill`` (parameters -> ``P`` nonzeros,
  ``q``, ``b``, ``l``, ``u``) and ``<name>_plan`` (QP answer -> planned inputs);
* ``main.c`` (a small command-line example), ``Makefile`` and ``README.md``.

The C needs neither CasADi nor Python: ``gcc -std=c99 -Wall -Werror -O2 main.c <name>_data.c
-lm`` builds the example.

With ``solver`` in ``"daqp"``, ``"osqp"``, ``"qrqp"`` it writes a complete controller instead:
``int <name>_step(const double* params, double* u_plan)`` in ``<name>.c``/``<name>.h``
(default name ``"deepc"``: ``deepc_step``), which checks the parameters, solves the QP and
returns a nonzero status when the solver fails, the plan is not finite, violates an input
bound, or a KKT residual exceeds the tolerance. With osqp and qrqp the solve is the
CasADi-generated ``<name>_solver`` (``<name>_solver.c``: QP data, the ``conic`` solve, the plan
and three scaled KKT residuals, built on :func:`deepc_casadi.casadi_function.conic_qp`). With
daqp, ``<name>.c`` evaluates the QP data as above and calls DAQP's C library itself,
warm-started from the previous call's active set with its factorization kept (static state,
``<name>_reset()``), solves a rejected answer again, polishes the answer on its active set and
computes the residuals in C. DAQP and OSQP are linked from the static libraries of the casadi
wheel, copied into ``solver/`` with their headers and licences. The C, Makefile and README
text are the templates of ``deepc_casadi/templates/export``.
"""

from __future__ import annotations

import keyword
import os
import platform
import re
import shutil
import sys
import tempfile
from collections.abc import Iterable
from functools import cache
from importlib import resources
from pathlib import Path
from string import Template
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .codegen import generate_source
from .compiler import code_size, opt_level
from .fileio import atomic_copy, atomic_write_text
from .problem import row_space_basis, symbol_for

if TYPE_CHECKING:  # pragma: no cover
    from .controller import DeePC
    from .forms import QPForm

__all__ = ["export_c", "C_KEYWORDS"]

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary main".split()
)
_TEMPLATES = ("templates", "export")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_PER_LINE = 8


@cache
def _template(rel: str) -> Template:
    path = resources.files(__package__).joinpath(*_TEMPLATES, *rel.split("/"))
    return Template(path.read_text(encoding="utf-8"))


def _render(rel: str, **values: object) -> str:
    """The template ``templates/export/<rel>`` with every ``${key}`` replaced."""
    return _template(rel).substitute(values)


def _fragment(rel: str, **values: object) -> str:
    """A rendered part of a file (its template's final newline dropped)."""
    text = _render(rel, **values)
    return text[:-1] if text.endswith("\n") else text


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _IDENT.match(name):
        raise ValueError(
            f"name must be a valid C identifier (letters, digits, '_', not starting with a "
            f"digit), got {name!r}"
        )
    if name in C_KEYWORDS or keyword.iskeyword(name) or name.startswith("casadi"):
        raise ValueError(f"name {name!r} is reserved (C keyword, 'main' or 'casadi*' prefix)")
    if len(name) > 40:
        raise ValueError(f"name must have at most 40 characters, got {len(name)}")
    return name


def _check_directory(directory: str | os.PathLike) -> Path:
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise NotADirectoryError(f"export directory {str(d)!r} exists and is not a directory")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create the export directory {str(d)!r}: {exc}") from exc
    if not os.access(d, os.W_OK | os.X_OK):
        raise PermissionError(f"export directory {str(d)!r} is not writable")
    return d


def _fmt_real(x: float) -> str:
    x = float(x)
    if not np.isfinite(x):
        raise ValueError("internal error: non-finite constant in the exported structure")
    s = repr(x)
    return s if ("e" in s or "." in s) else s + ".0"


def _c_array(ctype: str, cname: str, values: Iterable, comment: str = "") -> str:
    vals = list(values)
    real = ctype.endswith("real")
    items = [_fmt_real(v) if real else str(int(v)) for v in vals] or ["0"]  # no empty arrays
    lines = ["  " + ", ".join(items[k : k + _PER_LINE]) for k in range(0, len(items), _PER_LINE)]
    head = f"/* {comment} */\n" if comment else ""
    return (
        f"{head}static const {ctype} {cname}[{max(len(vals), 1)}] = {{\n"
        + ",\n".join(lines)
        + "\n};\n"
    )


def _renamed_data_fn(fn: ca.Function, cname: str) -> ca.Function:
    p = symbol_for(fn)
    out = ca.densify(fn(p))
    return ca.Function(cname, [p], [out], ["p"], ["data"])


def _form_text(form: QPForm, part: str, **common: object) -> str:
    """The form's README paragraph: its template (``<part>_<stem>.md.in``) or its
    description."""
    if form.export_template is None:
        return form.description
    fields = {**common, **form.export_fields()}  # the form's values win
    return _fragment(f"{part}_{form.export_template}.md.in", **fields)


def _structure_header(ctrl: DeePC, name: str) -> str:
    form, spec = ctrl.form, ctrl.spec
    N = name.upper()
    os_ = form.out_slices
    plan, plan_of = form.plan_matrix()
    macros = {
        "N": form.n,
        "N_EQ": form.n_eq,
        "N_IN": form.n_in,
        "N_PARAMS": spec.n_params,
        "N_U": spec.m,
        "N_Y": spec.p,
        "T_INI": spec.T_ini,
        "HORIZON": spec.N,
        "NC": spec.Nc,
        "P_NNZ": form.P.nnz,
        "P_NVAR": form.P_var.size,
        "A_NNZ": form.A.nnz,
        "C_NNZ": form.C.nnz,
        "OUT_P": os_["P"].start,
        "OUT_Q": os_["q"].start,
        "OUT_B": os_["b"].start,
        "OUT_L": os_["l"].start,
        "OUT_U": os_["u"].start,
        "N_OUT": os_["u"].stop,
        "N_PLAN": plan.shape[0],
        "PLAN_IN": plan.shape[1],
        **form.export_macros(),
    }
    for k, s in spec.param_slices().items():
        macros[f"PAR_{k.upper()}"] = s.start
    arrays = []
    for mat_name, M in (("P", form.P), ("A", form.A), ("C", form.C)):
        M = M.tocsc()
        arrays.append(_c_array("int", f"{name}_{mat_name}_colptr", M.indptr, f"{mat_name} colptr"))
        arrays.append(_c_array("int", f"{name}_{mat_name}_rowind", M.indices))
        data, what = M.data, "values"
        if mat_name == "P":
            # the varying entries are written by <name>_fill; their value at p = 0 can be
            # inf (1/λ_y of an ℓ2 slack in the ℓ1 dual), which C cannot hold as a constant
            data = data.copy()
            data[form.P_var] = 0.0
            what = "constant values (P_var entries: 0, written by <name>_fill)"
        arrays.append(_c_array("casadi_real", f"{name}_{mat_name}_data", data, what))
    arrays.append(
        _c_array("int", f"{name}_P_var", form.P_var, "indices into P data of varying nonzeros")
    )
    arrays.append(
        _c_array(
            "casadi_real",
            f"{name}_plan_matrix",
            plan.ravel(),
            f"row-major {plan.shape[0]} x {plan.shape[1]}: u_plan = plan_matrix * {plan_of}",
        )
    )
    return _render(
        "qp_data/structure.h.in",
        name=name,
        NAME=N,
        kind=form.kind,
        macros=_macro_lines(N, macros),
        arrays="\n".join(arrays),
        data_fn=f"{name}_data",
    )


def _macro_lines(prefix: str, macros: dict[str, int]) -> str:
    return "\n".join(f"#define {prefix}_{k} {v}" for k, v in macros.items())


def _read_params(N: str) -> str:
    """C lines of both example programs: ``-t K`` and the parameters (argv or stdin) into
    ``p``; they need ``argc``, ``argv``, ``p``, ``repeat``, ``first`` and ``k`` declared."""
    return _render("read_params.c.in", NAME=N)


def _main_c(name: str) -> str:
    N = name.upper()
    return _render("qp_data/main.c.in", name=name, NAME=N, read_params=_read_params(N))


def _makefile(name: str, opt: str) -> str:
    return _render("qp_data/Makefile.in", name=name, opt=opt)


def _num(x: float) -> str:
    # shortest round-trip form: the README states the exported numbers exactly
    x = float(x)
    return repr(x) if np.isfinite(x) else ("inf" if x > 0 else "-inf")


def _weight(M: np.ndarray) -> str:
    M = np.asarray(M, dtype=float)
    if np.array_equal(M, np.diag(np.diag(M))):
        return "diag(" + ", ".join(_num(v) for v in np.diag(M)) + ")"
    return "[" + "; ".join(", ".join(_num(v) for v in row) for row in M) + "]"


_REG_TEXT = {
    "l1": "‖{v}‖₁",
    "l2": "‖{v}‖₂²",
    "projection": "‖(I − Π) {v}‖₂²",
}


def _problem_section(ctrl: DeePC, hard_note: str) -> str:
    """README section: the problem the export solves, with every setting frozen into it."""
    spec = ctrl.spec
    rows = []
    for kind, lo, hi in (("u", spec.u_min, spec.u_max), ("y", spec.y_min, spec.y_max)):
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if np.isfinite(a) or np.isfinite(b):
                rows.append(f"| `{kind}{i + 1}` | {_num(a)} | {_num(b)} |")
    has_y = bool(np.isfinite(spec.y_min).any() or np.isfinite(spec.y_max).any())
    has_u = bool(np.isfinite(spec.u_min).any() or np.isfinite(spec.u_max).any())
    if rows:
        which = ("Input " if has_u else "") + ("and " if has_u and has_y else "")
        bounds = _fragment(
            "bounds.md.in",
            rows="\n".join(rows),
            which=which + ("output " if has_y else ""),
            hard_note=hard_note,
        )
    else:
        bounds = "There are no input or output bounds."
    return _render(
        "problem.md.in",
        reg_g=spec.reg_g,
        reg_y=spec.reg_y,
        reg_g_text=_REG_TEXT[spec.reg_g].format(v="g"),
        reg_y_text=_REG_TEXT[spec.reg_y].format(v="σ_y"),
        proj="\n" + _fragment("projection.md.in") if spec.reg_g == "projection" else "",
        m=spec.m,
        p=spec.p,
        T_ini=spec.T_ini,
        horizon=spec.N,
        Nc=spec.Nc,
        Q=_weight(spec.Q),
        R=_weight(spec.R),
        lambda_g=_num(ctrl.lambda_g),
        lambda_y="none" if ctrl.lambda_y is None else _num(ctrl.lambda_y),
        bounds=bounds,
        terms=_terms_text(spec),
    )


def _terms_text(spec) -> str:
    """The README's table of the general terms (empty for the basic problem)."""
    if spec.is_basic():
        return ""

    def vec(v) -> str:
        return "[" + ", ".join(_num(x) for x in np.atleast_1d(v)) + "]"

    values = {
        "R_delta": lambda: _weight(spec.R_delta),
        "du_min/du_max": lambda: f"{vec(spec.du_min)} / {vec(spec.du_max)} (every step)",
        "y_bounds='soft'": lambda: f"λ_s = {_num(spec.lambda_s)}",
        "lambda_u": lambda: f"λ_u = {_num(spec.lambda_u)}, reg_u = '{spec.reg_u}'",
        "lambda_y=None": lambda: "Yp g = y_ini exactly (no slack σ_y)",
        "lambda_proj": lambda: f"λ_proj = {_num(spec.lambda_proj)}",
        "terminal_steps": lambda: f"the last {spec.terminal_steps} steps: y = y_ref, u = u_ref",
        "per-call bounds": lambda: "rows on every side of every bound (parameters below)",
        "extra_cost": lambda: "the user's convex quadratic of (u, y, g)",
        "extra_constraints": lambda: f"{spec.extra.n_cons} affine rows e(u, y, g) <= 0",
    }
    rows = [f"| `{k}` | {values[k]()} |" for k in spec.general_terms()]
    if spec.bound_params:
        rows.append("| bounds | parameters of each call (`u_lo` ... `y_hi` below) |")
    return "\n" + _fragment("terms.md.in", rows="\n".join(rows))


def _readme(ctrl: DeePC, name: str, opt: str, sizes: dict[str, int]) -> str:
    form, spec = ctrl.form, ctrl.spec
    zs = "\n".join(f"| `{k}` | {s.start} | {s.stop - s.start} |" for k, s in form.z_slices.items())
    d = form.extra.get("z_scale")
    scaled = {
        k: sorted({int(v) for v in np.log2(d[s])})
        for k, s in form.z_slices.items()
        if d is not None and np.any(d[s] != 1.0)
    }
    if scaled:
        exps = "; ".join(f"`{k}`: {', '.join(map(str, e))}" for k, e in scaled.items())
        zs += "\n\n" + _fragment("qp_data/scaled.md.in", exponents=exps)
    outs = "\n".join(
        f"| {k} | {s.start} | {s.stop - s.start} |" for k, s in form.out_slices.items()
    )
    common = {"name": name, "Nc": spec.Nc, "n": form.n, "n_in": form.n_in}
    form_text = _form_text(form, "qp_data/form", n_plan=spec.m * spec.N, **common)
    hard_note = "a window in which they cannot all be met is an infeasible QP."
    return _render(
        "qp_data/README.md.in",
        name=name,
        NAME=name.upper(),
        opt=opt,
        m=spec.m,
        p=spec.p,
        T_ini=spec.T_ini,
        horizon=spec.N,
        Nc=spec.Nc,
        reg_g=spec.reg_g,
        reg_y=spec.reg_y,
        n_params=spec.n_params,
        last_param=spec.n_params - 1,
        problem_section=_problem_section(ctrl, hard_note),
        n=form.n,
        n_eq=form.n_eq,
        n_in=form.n_in,
        P_nnz=form.P.nnz,
        P_nvar=form.P_var.size,
        form_text=form_text,
        zs=zs,
        par_rows=_param_table(ctrl),
        outs=outs,
        files=_files_table(sizes),
    )


def _files_table(sizes: dict[str, int]) -> str:
    return "\n".join(f"| `{k}` | {v:,} |" for k, v in sizes.items())


# ---------------------------------------------------------------------- solver export

#: conic plugins whose generated C can be exported, and what each needs at link time
SOLVERS = ("daqp", "osqp", "qrqp")
_LIBS = {
    "daqp": {
        "archives": ("libdaqpstat.a",),
        "headers": ("daqp",),
        "licenses": (("daqp-external/LICENSE", "LICENSE-daqp"),),
        "license_text": "MIT",
    },
    "osqp": {
        "archives": ("libosqpstatic.a",),
        "headers": ("osqp",),
        "licenses": (
            ("osqp-external/LICENSE", "LICENSE-osqp"),
            ("osqp-external-build/_deps/qdldl-src/LICENSE", "LICENSE-qdldl"),
        ),
        "license_text": "Apache-2.0, OSQP and QDLDL",
    },
    "qrqp": {"archives": (), "headers": (), "licenses": (), "license_text": ""},
}
#: status codes of <name>_step (also written as macros into <name>.h)
STATUS = {
    "OK": (0, "solved, and every check passed"),
    "EPARAM": (1, "a parameter is not finite, or lambda_g or lambda_y is not positive"),
    "ESOLVER": (2, "the QP solver reported failure (its exit flag, or no memory slot)"),
    "ENONFINITE": (3, "u_plan or a residual is NaN or infinite"),
    "EBOUNDS": (4, "u_plan violates an input bound by more than TOL (1 + abs(bound))"),
    "EKKT": (5, "a scaled KKT residual of the QP exceeds TOL"),
    "EGAP": (6, "the optimality certificate (l1 dual, daqp) exceeds TOL: not certified optimal"),
}
CHECKS = ("primal", "dual", "complementarity")
DEFAULT_TOL = 1e-6


def casadi_library_dir() -> Path:
    """The directory of the installed casadi package (static solver libraries, headers)."""
    return Path(ca.__file__).resolve().parent


def _check_solver(ctrl: DeePC, solver: str) -> None:
    if solver not in SOLVERS:
        raise ValueError(
            f"solver must be None or one of {SOLVERS} (the conic plugins whose C CasADi can "
            f"generate), got {solver!r}"
        )
    l1 = _l1_terms(ctrl.spec)
    if solver == "qrqp" and l1:
        raise ValueError(
            f"export_c(solver='qrqp') is refused for problems with an l1 term ({', '.join(l1)}"
            "): qrqp returned wrong plans on them while reporting success "
            "(docs/solver_notes.md), its generated C for the l1 dual is 7.4 MB, and on the "
            "paper system with an l1 slack it failed on 2 of 3 windows (0.4 s each). Use "
            "solver='daqp'."
        )
    ctrl.form.check_export(solver)


def _l1_terms(spec) -> list[str]:
    """The terms of ``spec`` that make an ℓ1 norm (slacks without curvature in the QP)."""
    out = [f"{k}='l1'" for k in ("reg_g", "reg_y") if getattr(spec, k) == "l1"]
    if spec.hard_window and "reg_y='l1'" in out:
        out.remove("reg_y='l1'")  # no σ_y with a hard past window
    if spec.y_bounds == "soft":
        out.append("y_bounds='soft'")
    if spec.lambda_u is not None and spec.reg_u == "l1":
        out.append("lambda_u with reg_u='l1'")
    return out


def _export_options(ctrl: DeePC, solver: str) -> dict:
    """Options of the exported solve on top of ``casadi_function._default_options``."""
    # the C step must know when the solver failed: CasADi's generated code then returns 1
    opts: dict = {"error_on_fail": True}
    form_opts = ctrl.form.export_options(solver)
    if form_opts is not None:
        opts |= form_opts
    elif solver == "daqp" and _l1_terms(ctrl.spec):
        # singular Hessian (ℓ1 slacks): proximal iterations. The library's eta_prox = 1e-12
        # is below what they reach in double precision: DAQP then stops at its iteration
        # limit (exit -4) with a good point, which error_on_fail rejects; 1e-10 converges
        # (plans within 1e-9 of DeePC.solve on the paper system)
        opts["daqp"] = {"eps_prox": 1e-2, "eta_prox": 1e-10}
    elif solver == "osqp":
        # measured on the paper system (l2 + u bounds, λ_g = 1e-3): the default Ruiz scaling
        # left a 4.5e-6 plan error after polishing; unscaled with more refinement steps the
        # error was 7e-13 and the solve 2-7x faster
        opts["osqp"] = {"scaling": 0, "polish_refine_iter": 50}
    return opts


def _inf_norm(v: ca.MX) -> ca.MX:
    return ca.mmax(ca.fabs(v)) if v.numel() else ca.MX(0)


def _structural_infinities(ctrl: DeePC) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``C`` whose lower/upper bound is infinite for every parameter value.

    The infinite bounds are constants of the problem (absent bounds, ``s >= 0``, ``μ >= 0``),
    so one evaluation with positive weights finds them."""
    spec, form = ctrl.spec, ctrl.form
    par = np.zeros(spec.n_params)
    sl = spec.param_slices()
    par[sl["lambda_g"]] = 1.0
    par[sl["lambda_y"]] = 1.0
    out = np.asarray(form.data_fn(par)).ravel()
    lo, hi = out[form.out_slices["l"]], out[form.out_slices["u"]]
    return np.isinf(lo), np.isinf(hi)


def _kkt_residuals(
    qp: dict, x: ca.MX, lam: ca.MX, n_eq: int, inf_lo: np.ndarray, inf_hi: np.ndarray
) -> ca.MX:
    """The three scaled KKT residuals (primal, dual, complementarity) of ``x, lam`` for the
    QP ``qp`` of ``conic_qp``; rows whose bound is structurally infinite (``inf_lo``,
    ``inf_hi``) count only through a multiplier that pushes against them."""
    K, H, q, b, lo, hi = (qp[k] for k in ("K", "H", "q", "b", "l", "u"))
    Kx = ca.mtimes(K, x)
    Ax, Cx, lam_c = Kx[:n_eq], Kx[n_eq:], lam[n_eq:]
    fl, fh = np.flatnonzero(~inf_lo).tolist(), np.flatnonzero(~inf_hi).tolist()
    il, ih = np.flatnonzero(inf_lo).tolist(), np.flatnonzero(inf_hi).tolist()
    # a per-call bound may be ±inf in a call: it then scales nothing, and a multiplier on
    # it counts as one against an absent side
    fin_l, fin_h = ca.fabs(lo[fl]) < np.inf, ca.fabs(hi[fh]) < np.inf
    viol = ca.vertcat(Ax - b, ca.fmax(0, lo[fl] - Cx[fl]), ca.fmax(0, Cx[fh] - hi[fh]))
    bound_scale = ca.vertcat(b, ca.if_else(fin_l, lo[fl], 0), ca.if_else(fin_h, hi[fh], 0))
    s_prim = 1 + ca.fmax(_inf_norm(Kx), _inf_norm(bound_scale))
    r_prim = _inf_norm(viol) / s_prim

    Hx, Kt_lam = ca.mtimes(H, x), ca.mtimes(K.T, lam)
    r_dual = _inf_norm(Hx + q + Kt_lam) / (
        1 + ca.fmax(_inf_norm(Hx), ca.fmax(_inf_norm(q), _inf_norm(Kt_lam)))
    )
    comp = ca.vertcat(
        ca.fmax(0, lam_c[fh]) * ca.if_else(fin_h, ca.fmax(0, hi[fh] - Cx[fh]), 1),
        ca.fmax(0, -lam_c[fl]) * ca.if_else(fin_l, ca.fmax(0, Cx[fl] - lo[fl]), 1),
        ca.fmax(0, lam_c[ih]),  # a multiplier pushing against an absent upper bound
        ca.fmax(0, -lam_c[il]),
    )
    r_comp = _inf_norm(comp) / ((1 + _inf_norm(lam_c)) * s_prim)
    return ca.vertcat(r_prim, r_dual, r_comp)


def _solver_function(
    ctrl: DeePC, solver: str, fname: str, solver_options: dict | None
) -> ca.Function:
    """``fname(p) -> (u_plan[N m], residuals[3])``: QP data, conic solve, plan, KKT residuals.

    The residuals are the scaled infinity norms of the KKT conditions of the solved QP in
    CasADi's convention (Lagrangian ``f + lam_aᵀ(Kx)``, ``lam_a > 0`` at an active upper
    bound): primal ``max(|Ax - b|, l - Cx, Cx - u, 0)``, dual ``|Hx + q + Kᵀlam_a|``,
    complementarity (products of multipliers with bound slacks, and multipliers of the wrong
    sign or on an infinite bound)."""
    from .casadi_function import _merge as _merge_options
    from .casadi_function import conic_qp

    form = ctrl.form
    par = ca.MX.sym("p", ctrl.spec.n_params)
    opts = _merge_options(_export_options(ctrl, solver), solver_options)
    qp = conic_qp(ctrl, par, solver, opts, fname)
    sol = qp["sol"]
    x, lam = sol["x"], sol["lam_a"]
    n_eq = form.n_eq
    plan, reads = form.plan_matrix()
    # the plan reads the primal solution or the first multipliers of the rows of C
    v = x if reads == "z" else lam[n_eq : n_eq + plan.shape[1]]
    u_plan = ca.mtimes(ca.DM(plan), v)

    residuals = _kkt_residuals(qp, x, lam, n_eq, *_structural_infinities(ctrl))
    return ca.Function(fname, [par], [u_plan, residuals], ["p"], ["u_plan", "residuals"])


def _bounds_array(cname: str, values: np.ndarray) -> str:
    items = [
        ("INFINITY" if v > 0 else "-INFINITY") if np.isinf(v) else _fmt_real(v) for v in values
    ]
    return f"static const double {cname}[{len(items)}] = {{{', '.join(items)}}};\n"


#: kinds of a per-call bound entry in the C parameter check (``<name>_bound_kind``)
_SIDE_ABSENT, _SIDE_FINITE, _SIDE_ANY = 0, 1, 2


def _bound_kinds(spec) -> np.ndarray:
    """Per entry of ``[u_lo; u_hi; y_lo; y_hi]``: a side the QP has no rows for (its value
    must stay the constructor's ``±inf``), a row whose bound must be finite, or (with
    ``per_call_bounds``) a row whose bound may be ``±inf`` in a call."""
    if not spec.bound_params:
        return np.zeros(0, dtype=int)
    out = []
    for v in spec.stacked_bounds():
        if spec.per_call_bounds:
            out.append(np.full(v.size, _SIDE_ANY))
        else:
            out.append(np.where(np.isfinite(v), _SIDE_FINITE, _SIDE_ABSENT))
    return np.concatenate(out)


def _step_checks(ctrl: DeePC, name: str) -> dict[str, str]:
    """The C step's parameter check (``<name>_params_ok``) and the input bounds its plan is
    checked against: constants per channel, or this call's bounds where they are
    parameters."""
    spec, N = ctrl.spec, name.upper()
    kinds = _bound_kinds(spec)
    params_ok = _render(
        "controller/params_ok.c.in",
        name=name,
        NAME=N,
        hard_window=int(spec.hard_window),
        n_bound=kinds.size,
        bound_kinds=_c_array("int", f"{name}_bound_kind", kinds) if kinds.size else "",
        bound_start=f"{N}_PAR_U_LO" if kinds.size else "0",
    )
    if spec.bound_params:
        return {
            "u_bound_arrays": "",
            "params_ok": params_ok,
            "u_lo_k": f"params[{N}_PAR_U_LO + k]",
            "u_hi_k": f"params[{N}_PAR_U_HI + k]",
        }
    arrays = _bounds_array(f"{name}_u_min", spec.u_min) + _bounds_array(f"{name}_u_max", spec.u_max)
    return {
        "u_bound_arrays": "/* Input bounds per channel (+-INFINITY where absent). */\n" + arrays,
        "params_ok": params_ok,
        "u_lo_k": f"{name}_u_min[k % {N}_N_U]",
        "u_hi_k": f"{name}_u_max[k % {N}_N_U]",
    }


def _step_header(ctrl: DeePC, name: str, solver: str) -> str:
    spec = ctrl.spec
    N = name.upper()
    macros = {
        "N_PARAMS": spec.n_params,
        "N_PLAN": spec.N * spec.m,
        "N_U": spec.m,
        "N_Y": spec.p,
        "T_INI": spec.T_ini,
        "HORIZON": spec.N,
        "N_RESIDUALS": len(CHECKS),
    }
    for k, s in spec.param_slices().items():
        macros[f"PAR_{k.upper()}"] = s.start
    if solver == "daqp":
        macros |= {"N_PRIMAL": ctrl.form.n, "N_ROWS": ctrl.form.n_eq + ctrl.form.n_in}
    status = "\n".join(f"#define {N}_{k} {c}  /* {w} */" for k, (c, w) in STATUS.items())
    return _render(
        "controller/step.h.in",
        name=name,
        NAME=N,
        solver=solver,
        macros=_macro_lines(N, macros),
        status_macros=status,
        extra_api=_fragment("controller/warm_api.h.in", name=name, NAME=N) + "\n"
        if solver == "daqp"
        else "",
    )


def _step_source(ctrl: DeePC, name: str, solver: str) -> str:
    return _render(
        "controller/step.c.in",
        name=name,
        NAME=name.upper(),
        solver=solver,
        solver_fn=f"{name}_solver",
        tol=repr(DEFAULT_TOL),
        **_step_checks(ctrl, name),
    )


def _solver_main_c(name: str, solver: str) -> str:
    N = name.upper()
    daqp = solver == "daqp"
    return _render(
        "controller/main.c.in",
        name=name,
        NAME=N,
        read_params=_read_params(N),
        extra_doc=', "iterations i", "attempts a"' if daqp else "",
        extra_print=_render("controller/daqp_print.c.in", name=name) if daqp else "",
    )


def _sources(name: str, solver: str) -> tuple[list[str], list[str]]:
    """(C sources, headers) of an exported controller, as the Makefile lists them."""
    if solver == "daqp":
        return ["main.c", f"{name}.c", f"{name}_data.c"], [
            f"{name}.h",
            f"{name}_data.h",
            f"{name}_structure.h",
        ]
    return ["main.c", f"{name}.c", f"{name}_solver.c"], [f"{name}.h", f"{name}_solver.h"]


def _solver_flags(solver: str) -> tuple[list[str], list[str]]:
    """(include flags, link inputs) for the files of the export directory."""
    libs = _LIBS[solver]
    inc = ["-Isolver/include"] if libs["headers"] else []
    link = [f"solver/lib/{a}" for a in libs["archives"]]
    return inc, [*link, "-lm"]


def _solver_makefile(name: str, solver: str, opt: str) -> str:
    inc, link = _solver_flags(solver)
    srcs, headers = _sources(name, solver)
    return _render(
        "controller/Makefile.in",
        solver=solver,
        opt=opt,
        cppflags=" ".join(inc),
        ldlibs=" ".join(link),
        srcs=" ".join(srcs),
        deps=" ".join(srcs + headers),
    )


def _copy_solver_library(solver: str, d: Path) -> dict[str, Path]:
    """Copy the solver's static archives, headers and licences from the casadi wheel."""
    libs = _LIBS[solver]
    if not (libs["archives"] or libs["headers"]):
        return {}
    src = casadi_library_dir()
    written: dict[str, Path] = {}
    (d / "solver" / "lib").mkdir(parents=True, exist_ok=True)
    for a in libs["archives"]:
        f = src / a
        if not f.is_file():
            raise FileNotFoundError(
                f"export_c(solver={solver!r}) needs {a} from the casadi wheel, not found in "
                f"{src} (a casadi built without {solver}?)"
            )
        atomic_copy(f, d / "solver" / "lib" / a)
        written[f"solver/lib/{a}"] = d / "solver" / "lib" / a
    for h in libs["headers"]:
        hd = src / "include" / h
        if not hd.is_dir():
            raise FileNotFoundError(f"headers {hd} of {solver} not found in the casadi wheel")
        target = d / "solver" / "include" / h
        target.mkdir(parents=True, exist_ok=True)
        for f in sorted(hd.iterdir()):
            if f.is_file():
                atomic_copy(f, target / f.name)
                written[f"solver/include/{h}/{f.name}"] = target / f.name
    for rel, new in libs["licenses"]:
        f = src / "include" / "licenses" / rel
        if f.is_file():
            atomic_copy(f, d / "solver" / new)
            written[f"solver/{new}"] = d / "solver" / new
    return written


def _param_table(ctrl: DeePC) -> str:
    spec = ctrl.spec
    what = {
        "u_ini": f"past inputs, {spec.T_ini} samples × {spec.m} channels, time-major",
        "y_ini": f"past outputs, {spec.T_ini} samples × {spec.p} channels, time-major",
        "y_ref": f"output reference, {spec.N} samples × {spec.p} channels, time-major",
        "u_ref": f"input reference, {spec.N} samples × {spec.m} channels, time-major",
        "lambda_g": "weight λ_g of the regularizer on g (> 0)",
        "lambda_y": "weight λ_y of the slack regularizer (> 0)"
        if not spec.hard_window
        else "not read (a hard past window, `lambda_y=None`); any finite value",
        **_bound_param_text(spec),
    }
    if spec.extra is not None and spec.n_extra:
        shapes = ", ".join(f"`{k}` {v}" for k, v in spec.extra.shapes.items())
        what["extra"] = f"parameters of extra_cost/extra_constraints, row-major: {shapes}"
    return "\n".join(
        f"| `{k}` | {s.start} | {s.stop - s.start} | {what[k]} |"
        for k, s in spec.param_slices().items()
    )


def _param_rule(spec) -> str:
    """The README's sentence of what the C step's parameter check accepts."""
    lam = "λ_g > 0" if spec.hard_window else "λ_g, λ_y > 0"
    which = "every entry but the bound blocks" if spec.bound_params else "every entry"
    rule = f"{which} finite and {lam}"
    if spec.hard_window:
        rule += " (λ_y is not read: a hard past window)"
    if spec.bound_params:
        rule += (
            "; the bound blocks without NaN, each lower bound at most its upper one, finite or "
            "±inf as the parameter table says for each side"
        )
    return rule


def _bound_param_text(spec) -> dict[str, str]:
    """The README's meaning of the per-call bound blocks, with the rule the C step checks."""
    if not spec.bound_params:
        return {}
    if spec.per_call_bounds:
        rule = "±inf where a step has none (a row on every side)"
    else:
        rule = "finite where the controller has the bound, ±inf (unchanged) where it has none"
    out = {}
    for k, ch, n, side in (
        ("u_lo", "input", spec.m, "lower"),
        ("u_hi", "input", spec.m, "upper"),
        ("y_lo", "output", spec.p, "lower"),
        ("y_hi", "output", spec.p, "upper"),
    ):
        out[k] = f"{ch} {side} bounds, {spec.N} steps × {n} channels, time-major; {rule}"
    return out


def _solver_readme(
    ctrl: DeePC,
    name: str,
    solver: str,
    opt: str,
    sizes: dict[str, int],
    solver_options: dict | None = None,
) -> str:
    form, spec = ctrl.form, ctrl.spec
    N = name.upper()
    inc, link = _solver_flags(solver)
    srcs, _ = _sources(name, solver)
    build = " ".join(["gcc -std=c99 -Wall -Werror", opt, *inc, *srcs, *link])
    libs = _LIBS[solver]
    if libs["archives"]:
        lib_text = _fragment(
            "controller/lib_static.md.in",
            solver=solver,
            archives=", ".join(libs["archives"]),
            casadi_dir=casadi_library_dir(),
            casadi_version=ca.__version__,
            licenses=libs["license_text"],
            platform=sys.platform,
            machine=platform.machine(),
        )
    else:
        lib_text = _fragment("controller/lib_qrqp.md.in", name=name)
    sizes_n = {"n": form.n, "n_eq": form.n_eq, "n_in": form.n_in, "Nc": spec.Nc}
    plan_text = _form_text(form, "controller/plan", name=name, n_plan=spec.m * spec.N, **sizes_n)
    status = "\n".join(f"| `{N}_{k}` | {c} | {w} |" for k, (c, w) in STATUS.items())
    if solver == "daqp":
        settings = _daqp_settings(ctrl, solver_options)
        eps = settings.get("eps_prox", 0.0)
        solve_text = _fragment(
            "controller/solve_daqp.md.in",
            name=name,
            NAME=N,
            plan_text=plan_text,
            eps_prox=_num(eps),
            fallback_eps=" then ".join(map(_num, DAQP_FALLBACK_EPS_PROX)),
        )
    else:
        solve_text = _fragment(
            "controller/solve_casadi.md.in", name=name, NAME=N, plan_text=plan_text, solver=solver
        )
    infeasible = _fragment("controller/infeasible.md.in", solver=solver, NAME=N)
    return _render(
        "controller/README.md.in",
        name=name,
        NAME=N,
        solver=solver,
        m=spec.m,
        p=spec.p,
        T_ini=spec.T_ini,
        horizon=spec.N,
        Nc=spec.Nc,
        reg_g=spec.reg_g,
        reg_y=spec.reg_y,
        problem_section=_problem_section(ctrl, infeasible),
        build=build,
        last_param=spec.n_params - 1,
        lib_text=lib_text,
        n_params=spec.n_params,
        par_rows=_param_table(ctrl),
        solve_text=solve_text,
        no_polish="" if solver == "daqp" else "no active-set polish, ",
        param_rule=_param_rule(spec),
        generated_c=srcs[-1],
        tol=f"{DEFAULT_TOL:g}",
        status=status,
        files=_files_table(sizes),
    )


def _default_name(solver: str | None) -> str:
    return "deepc_qp" if solver is None else "deepc"


def export_c(
    ctrl: DeePC,
    directory: str | os.PathLike,
    name: str | None = None,
    solver: str | None = None,
    *,
    solver_options: dict | None = None,
) -> dict[str, Path]:
    """Write ``ctrl`` as standalone C: its QP data, or a complete controller with a QP solver.

    The data are frozen: the generated code holds the Hankel blocks (and everything computed
    from them) of the controller at the time of the call, as constants; a later
    :meth:`DeePC.update_data` does not change an export (export again for the new data).
    The terms of the general problem export with them; the parameter vector is then
    ``ctrl.qp_data(..., u_min=..., params=...)["params"]``, this call's bounds and the user
    terms' parameters included (docs/export.md, "The general problem's terms").

    Parameters
    ----------
    ctrl : DeePC
        A built controller.
    directory : str or PathLike
        Target directory (created if missing; existing files of the same names are replaced).
    name : str, optional
        Prefix of the files and C symbols; a valid C identifier. Default ``"deepc_qp"``
        without a solver and ``"deepc"`` with one (so the controller is ``deepc_step``).
    solver : {None, "daqp", "osqp", "qrqp"}
        None: the QP data only (``<name>_data.c``, ``<name>_structure.h``, ``main.c``,
        ``Makefile``, ``README.md``). A solver: the controller ``int <name>_step(const double*
        params, double* u_plan)`` in ``<name>.c``/``<name>.h`` with the CasADi-generated QP
        solve in ``<name>_solver.c``/``.h`` (``"daqp"``: the QP data files and DAQP called
        from ``<name>.c``, warm-started between calls); ``"daqp"`` and ``"osqp"`` link the static
        libraries of the casadi wheel, which are copied with their headers and licences into
        ``directory/solver/``; ``"qrqp"`` needs no library (refused with an ℓ1 term).
    solver_options : dict, optional
        Options of the ``conic`` plugin, merged into the library's defaults (see
        :func:`deepc_casadi.casadi_function.conic_qp`); for ``"daqp"`` only
        ``{"daqp": {setting: value}}`` with settings of :data:`DAQP_SETTINGS`.

    Returns
    -------
    dict of str to Path
        File name (relative to ``directory``) -> path of every written file.

    Raises
    ------
    ValueError
        ``name`` is not a valid C identifier; ``solver`` is unknown or refused for this
        problem (naming the term and the solver: :func:`_check_solver` and the form's
        ``check_export``); ``solver_options`` has keys the solver does not know.
    FileNotFoundError
        The solver's static library or headers are missing from the casadi installation.
    OSError
        ``directory`` cannot be created or written.
    """
    name = _check_name(_default_name(solver) if name is None else name)
    if solver is not None:
        _check_solver(ctrl, solver)
        if solver == "daqp":
            _daqp_settings(ctrl, solver_options)  # refused before anything is written
    elif solver_options is not None:
        raise ValueError("solver_options needs a solver (solver=None exports no solver)")
    d = _check_directory(directory)
    if solver is not None:
        return _export_controller(ctrl, d, name, solver, solver_options)
    form = ctrl.form
    fn = _renamed_data_fn(form.eval_fn, f"{name}_data")
    written = _generate_into(fn, d, f"{name}_data")
    opt = _opt_level_for(form.eval_fn)

    texts = {
        f"{name}_structure.h": _structure_header(ctrl, name),
        "main.c": _main_c(name),
        "Makefile": _makefile(name, opt),
    }
    for fname, text in texts.items():
        atomic_write_text(d / fname, text)
        written[fname] = d / fname
    sizes = {f: p.stat().st_size for f, p in written.items()}
    atomic_write_text(d / "README.md", _readme(ctrl, name, opt, sizes))
    written["README.md"] = d / "README.md"
    return written


def _generate_into(fn: ca.Function, d: Path, stem: str, *more: ca.Function) -> dict[str, Path]:
    """Generate ``fn`` (and the functions ``more``) as ``d/<stem>.c`` and ``.h`` (through a
    temporary directory)."""
    work = Path(tempfile.mkdtemp(prefix=".export_", dir=d))
    written: dict[str, Path] = {}
    try:
        if more:
            gen = ca.CodeGenerator(f"{stem}.c", {"with_header": True})
            for f in (fn, *more):
                gen.add(f)
            gen.generate(os.path.join(os.fspath(work), ""))
        else:
            generate_source(fn, work, f"{stem}.c")
        for fname in (f"{stem}.c", f"{stem}.h"):
            os.replace(work / fname, d / fname)
            written[fname] = d / fname
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return written


def _export_controller(
    ctrl: DeePC, d: Path, name: str, solver: str, solver_options: dict | None
) -> dict[str, Path]:
    if solver == "daqp":
        settings = _daqp_settings(ctrl, solver_options)
        fn = _renamed_data_fn(ctrl.form.eval_fn, f"{name}_data")
        more = [_cost_function(ctrl, f"{name}_cost")] if _has_certificate(ctrl) else []
        written = _generate_into(fn, d, f"{name}_data", *more)
        step = _daqp_step_source(ctrl, name, settings)
        texts = {f"{name}_structure.h": _structure_header(ctrl, name)}
    else:
        fn = _solver_function(ctrl, solver, f"{name}_solver", solver_options)
        written = _generate_into(fn, d, f"{name}_solver")
        step = _step_source(ctrl, name, solver)
        texts = {}
    opt = _opt_level_for(ctrl.form.eval_fn)
    written.update(_copy_solver_library(solver, d))
    texts |= {
        f"{name}.h": _step_header(ctrl, name, solver),
        f"{name}.c": step,
        "main.c": _solver_main_c(name, solver),
        "Makefile": _solver_makefile(name, solver, opt),
    }
    for fname, text in texts.items():
        atomic_write_text(d / fname, text)
        written[fname] = d / fname
    sizes = {f: p.stat().st_size for f, p in written.items()}
    atomic_write_text(
        d / "README.md", _solver_readme(ctrl, name, solver, opt, sizes, solver_options)
    )
    written["README.md"] = d / "README.md"
    return written


#: fields of DAQP's ``DAQPSettings`` (daqp/types.h of the casadi wheel) and their C types
DAQP_SETTINGS = {
    "primal_tol": float,
    "dual_tol": float,
    "zero_tol": float,
    "pivot_tol": float,
    "progress_tol": float,
    "cycle_tol": int,
    "iter_limit": int,
    "fval_bound": float,
    "eps_prox": float,
    "eta_prox": float,
    "rho_soft": float,
    "rel_subopt": float,
    "abs_subopt": float,
}


#: proximal weights of the exported DAQP step's other tries, in order (the export's own weight
#: left out): DAQP's proximal iterations reported feasible windows of the paper system
#: infeasible with one weight and solved them with another (λ_g = 1e-3, y_ref = [3, -2]: 1e-3
#: infeasible, 1e-5 solved; with a hard past window only 1e-6 did), and the weight 1e-3 ran
#: into the iteration limit on oscillating-masses where 1e-5 solved. A small weight's loose
#: answer is refused by the checks (residuals, polish, the ℓ1 duals' gap), not returned
DAQP_FALLBACK_EPS_PROX = (1e-5, 1e-6, 1e-3)


def _daqp_settings(ctrl: DeePC, solver_options: dict | None) -> dict[str, float | int]:
    """The DAQP settings of the exported step: the library's, the export's, the user's."""
    from .casadi_function import _default_options
    from .casadi_function import _merge as _merge_options

    extra = solver_options or {}
    if set(extra) - {"daqp"} or not isinstance(extra.get("daqp", {}), dict):
        raise ValueError(
            "solver_options of export_c(solver='daqp') must be {'daqp': {setting: value}} "
            f"with DAQP settings {sorted(DAQP_SETTINGS)}; got keys {sorted(extra)}"
        )
    unknown = set(extra.get("daqp", {})) - set(DAQP_SETTINGS)
    if unknown:
        raise ValueError(
            f"solver_options['daqp'] has unknown DAQP settings {sorted(unknown)}; known: "
            f"{sorted(DAQP_SETTINGS)}"
        )
    opts = _default_options("daqp", bool(_l1_terms(ctrl.spec)))
    opts = _merge_options(_merge_options(opts, _export_options(ctrl, "daqp")), extra)
    out: dict[str, float | int] = {}
    for k, v in opts["daqp"].items():
        kind = DAQP_SETTINGS[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or kind(v) != v:
            raise ValueError(f"solver_options['daqp'][{k!r}] must be a {kind.__name__}, got {v!r}")
        out[k] = kind(v)
    return out


def _daqp_step_source(ctrl: DeePC, name: str, settings: dict[str, float | int]) -> str:
    lines = "\n".join(f"  s->{k} = {v!r};" for k, v in settings.items())
    n_eq = ctrl.form.n_eq
    plan_from = f"{name}_x" if ctrl.form.plan_matrix()[1] == "z" else f"{name}_lam + {n_eq}"
    # rows of [A; C] that bound one variable (C rows only: an equality stays in the system)
    C = ctrl.form.C.tocsr()
    counts = np.diff(C.indptr)
    cols = np.full(n_eq + C.shape[0], -1)
    coefs = np.zeros(n_eq + C.shape[0])
    one = np.flatnonzero(counts == 1)
    one = one[C.data[C.indptr[one]] != 0]
    cols[n_eq + one] = C.indices[C.indptr[one]]
    coefs[n_eq + one] = C.data[C.indptr[one]]
    # proximal iterations (a singular Hessian) get more tries with other weights
    eps = settings.get("eps_prox", 0.0)
    fallback = [e for e in DAQP_FALLBACK_EPS_PROX if eps > 0 and e != eps]
    return _render(
        "controller/daqp_step.c.in",
        name=name,
        NAME=name.upper(),
        tol=repr(DEFAULT_TOL),
        settings=lines,
        plan_from=plan_from,
        unit_col=_c_array("int", f"{name}_unit_col", cols),
        unit_coef=_c_array("casadi_real", f"{name}_unit_coef", coefs),
        n_fallback=len(fallback),
        pin_enabled=int(ctrl.spec.per_call_bounds),
        fallback_eps=", ".join(map(repr, fallback)) or "0.0",
        **_gap_template(ctrl, name),
        **_step_checks(ctrl, name),
    )


def _gap_template(ctrl: DeePC, name: str) -> dict:
    """The C optimality certificate's constants: the dual forms (their plan read from the
    row multipliers) only; the data of ``M g`` and the gap's floor (``J(g)`` itself is the
    generated ``<name>_cost``, :func:`_cost_function`)."""
    if not _has_certificate(ctrl):
        return {"gap_enabled": 0, "gap_arrays": ""}
    spec, N = ctrl.spec, name.upper()
    M = np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf])
    macros = {
        "GAP_NM": M.shape[0],
        "GAP_FLOOR": repr(max(ctrl.check_tol * ctrl._checker.cost_scale, 1e-300)),
    }
    arrays = [
        _macro_lines(N, macros),
        _c_array("casadi_real", f"{name}_gap_M", M.ravel(), "row-major [Up; Yp; Uf; Yf]"),
    ]
    return {"gap_enabled": 1, "gap_arrays": "\n".join(arrays)}


def _has_certificate(ctrl: DeePC) -> bool:
    """Whether the DAQP step checks the duality certificate: the dual forms, whose plan is
    read from the row multipliers."""
    return ctrl.form.plan_matrix()[1] == "w"


def _cost_function(ctrl: DeePC, cname: str) -> ca.Function:
    """``cname(p, Mg, g) -> J``: the DeePC cost ``J(g, σ)`` of every term of the problem
    (:class:`~deepc_casadi.problem.DeePCCost`, no factor ½) at ``Mg = [Up; Yp; Uf; Yf] g``,
    with ``σ_y = Yp g - y_ini`` (none with a hard past window) and ``σ_u = Up g - u_ini``.

    Raises
    ------
    ValueError
        A ``reg_g`` the dual forms do not carry (``"projection"``, ``"l2"``).
    """
    spec = ctrl.spec
    if spec.reg_g != "l1":
        raise ValueError("internal error: the C certificate's cost is that of the l1 duals")
    m, pp, Ti, N = spec.m, spec.p, spec.T_ini, spec.N
    p = ca.SX.sym("p", spec.n_params)
    Mg = ca.SX.sym("Mg", (m + pp) * (Ti + N))
    g = ca.SX.sym("g", spec.Nc)
    sl = spec.param_slices()

    def par(k: str) -> ca.SX:
        return p[sl[k]]

    k1, k2, k3 = m * Ti, (m + pp) * Ti, (m + pp) * Ti + m * N
    up, yp, uf, yf = Mg[:k1], Mg[k1:k2], Mg[k2:k3], Mg[k3:]
    ey, eu = yf - par("y_ref"), uf - par("u_ref")
    J = ca.bilin(ca.DM(np.kron(np.eye(N), spec.Q)), ey, ey)
    J += ca.bilin(ca.DM(np.kron(np.eye(N), spec.R)), eu, eu)
    J += par("lambda_g") * ca.sum1(ca.fabs(g))

    def reg(kind: str, v: ca.SX) -> ca.SX:
        return ca.sum1(ca.fabs(v)) if kind == "l1" else ca.dot(v, v)

    if not spec.hard_window:
        J += par("lambda_y") * reg(spec.reg_y, yp - par("y_ini"))
    if spec.lambda_u is not None:
        J += spec.lambda_u * reg(spec.reg_u, up - par("u_ini"))
    if spec.R_delta is not None and np.any(spec.R_delta):
        du = uf - ca.vertcat(par("u_ini")[-m:], uf[:-m])
        J += ca.bilin(ca.DM(np.kron(np.eye(N), spec.R_delta)), du, du)
    if spec.y_bounds == "soft":
        over = ca.fmax(0, ca.fmax(yf - par("y_hi"), par("y_lo") - yf))
        J += spec.lambda_s * ca.sum1(over)
    if spec.lambda_proj > 0:
        B = ca.DM(row_space_basis(np.vstack([spec.Up, spec.Yp, spec.Uf]), spec.rank_rtol))
        h = g - ca.mtimes(B, ca.mtimes(B.T, g))
        J += spec.lambda_proj * ca.dot(h, h)
    if spec.extra is not None and spec.extra.has_cost:
        pe = par("extra") if "extra" in sl else ca.SX(0, 1)
        J += spec.extra.cost_fn(ca.vertcat(uf, yf, g), pe)
    return ca.Function(cname, [p, Mg, g], [J], ["p", "Mg", "g"], ["J"])


def _opt_level_for(data_fn: ca.Function) -> str:
    """gcc level of an export: the shared policy (:mod:`deepc_casadi.compiler`) on the QP
    data's code, which alone decides (the solver's own code and the constant arrays compile
    fast)."""
    cg = ca.CodeGenerator("size_probe")
    cg.add(data_fn)
    return opt_level(code_size(cg.dump()), exported=True)
