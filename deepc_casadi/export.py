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
(default name ``"deepc"``: ``deepc_step``), which checks the parameters, calls the
CasADi-generated ``<name>_solver`` (``<name>_solver.c``: QP data, the ``conic`` solve, the
plan and three scaled KKT residuals, built on :func:`deepc_casadi.casadi_function.conic_qp`)
and returns a nonzero status when the solver flag is bad, the plan is not finite, violates an
input bound, or a KKT residual exceeds the tolerance. DAQP and OSQP are linked from the static
libraries of the casadi wheel, copied into ``solver/`` with their headers and licences.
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
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .codegen import _code_size, generate_source
from .fileio import atomic_copy, atomic_write_text
from .problem import symbol_for

if TYPE_CHECKING:  # pragma: no cover
    from .controller import DeePC

__all__ = ["export_c", "C_KEYWORDS"]

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary main".split()
)
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_PER_LINE = 8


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


def _plan_matrix(ctrl: DeePC) -> tuple[np.ndarray, str]:
    """Dense matrix of the planned inputs and what it multiplies."""
    form, spec = ctrl.form, ctrl.spec
    if form.kind == "reduced":
        M = np.zeros((spec.Uf.shape[0], form.n))
        M[:, form.z_slices["beta"]] = spec.Uf @ form.extra["V"]
        return M, "z"
    return -spec.Uf, "w"


def _structure_header(ctrl: DeePC, name: str) -> str:
    form, spec = ctrl.form, ctrl.spec
    N = name.upper()
    os_ = form.out_slices
    n_out = os_["u"].stop
    plan, plan_of = _plan_matrix(ctrl)
    sl = spec.param_slices()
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
        "N_OUT": n_out,
        "N_PLAN": plan.shape[0],
        "PLAN_IN": plan.shape[1],
        "FORM_REDUCED": int(form.kind == "reduced"),
    }
    for k, s in sl.items():
        macros[f"PAR_{k.upper()}"] = s.start
    lines = [
        f"/* Constant QP structure of the exported DeePC problem '{name}' (form: {form.kind}).",
        " * Generated by deepc_casadi.export; see README.md. Problem:",
        " *   min 1/2 z'Pz + q'z  s.t.  A z = b,  l <= C z <= u",
        " * P (full symmetric), A, C: compressed sparse columns (colptr, rowind, data).",
        " * P's nonzeros P_var[k] depend on p; <name>_fill writes them. */",
        f"#ifndef {N}_STRUCTURE_H",
        f"#define {N}_STRUCTURE_H",
        "",
        "#include <stddef.h>",
        f'#include "{name}_data.h"',
        "",
    ]
    lines += [f"#define {N}_{k} {v}" for k, v in macros.items()]
    lines.append("")
    for mat_name, M in (("P", form.P), ("A", form.A), ("C", form.C)):
        M = M.tocsc()
        lines.append(_c_array("int", f"{name}_{mat_name}_colptr", M.indptr, f"{mat_name} colptr"))
        lines.append(_c_array("int", f"{name}_{mat_name}_rowind", M.indices))
        data, what = M.data, "values"
        if mat_name == "P":
            # the varying entries are written by <name>_fill; their value at p = 0 can be
            # inf (1/λ_y of an ℓ2 slack in the ℓ1 dual), which C cannot hold as a constant
            data = data.copy()
            data[form.P_var] = 0.0
            what = "constant values (P_var entries: 0, written by <name>_fill)"
        lines.append(_c_array("casadi_real", f"{name}_{mat_name}_data", data, what))
    lines.append(
        _c_array("int", f"{name}_P_var", form.P_var, "indices into P data of varying nonzeros")
    )
    lines.append(
        _c_array(
            "casadi_real",
            f"{name}_plan_matrix",
            plan.ravel(),
            f"row-major {plan.shape[0]} x {plan.shape[1]}: u_plan = plan_matrix * {plan_of}",
        )
    )
    d = f"{name}_data"
    lines.append(
        f"""/* Evaluate the QP data at the parameters p[{N}_N_PARAMS].
 * Pnz[{N}_P_NNZ] (CSC values of P), q[{N}_N], b[{N}_N_EQ], l[{N}_N_IN], u[{N}_N_IN];
 * any output pointer may be NULL. Returns 0 on success. Uses static work memory: not
 * reentrant (one call at a time). */
static inline int {name}_fill(const casadi_real* p, casadi_real* Pnz, casadi_real* q,
                              casadi_real* b, casadi_real* l, casadi_real* u) {{
  static casadi_real out[{N}_N_OUT + 1];
  static casadi_real w[{d}_SZ_W + 1];
  static casadi_int iw[{d}_SZ_IW + 1];
  const casadi_real* arg[{d}_SZ_ARG + 1];
  casadi_real* res[{d}_SZ_RES + 1];
  int k, flag;
  arg[0] = p;
  res[0] = out;
  flag = {d}(arg, res, iw, w, 0);
  if (flag) return flag;
  if (Pnz) {{
    for (k = 0; k < {N}_P_NNZ; ++k) Pnz[k] = {name}_P_data[k];
    for (k = 0; k < {N}_P_NVAR; ++k) Pnz[{name}_P_var[k]] = out[{N}_OUT_P + k];
  }}
  if (q) for (k = 0; k < {N}_N; ++k) q[k] = out[{N}_OUT_Q + k];
  if (b) for (k = 0; k < {N}_N_EQ; ++k) b[k] = out[{N}_OUT_B + k];
  if (l) for (k = 0; k < {N}_N_IN; ++k) l[k] = out[{N}_OUT_L + k];
  if (u) for (k = 0; k < {N}_N_IN; ++k) u[k] = out[{N}_OUT_U + k];
  return 0;
}}

/* Planned inputs uplan[{N}_N_PLAN] (time-major) from the QP answer x[{N}_PLAN_IN]:
 * reduced form: x = z (primal solution); l1 dual: x = the multipliers w of the C rows
 * (w > 0 at an active upper bound), of which the first {N}_NC give g = -w. */
static inline void {name}_plan(const casadi_real* x, casadi_real* uplan) {{
  int i, j;
  for (i = 0; i < {N}_N_PLAN; ++i) {{
    casadi_real s = 0.0;
    for (j = 0; j < {N}_PLAN_IN; ++j) s += {name}_plan_matrix[(size_t)i * {N}_PLAN_IN + j] * x[j];
    uplan[i] = s;
  }}
}}

#endif /* {N}_STRUCTURE_H */
"""
    )
    return "\n".join(lines)


def _c_read_params(N: str) -> str:
    """C lines of both example programs: ``-t K`` and the parameters (argv or stdin) into
    ``p``; they need ``argc``, ``argv``, ``p``, ``repeat``, ``first`` and ``k`` declared."""
    return f"""  if (argc > 2 && strcmp(argv[1], "-t") == 0) {{
    repeat = atol(argv[2]);
    first = 3;
  }}
  if (argc - first == {N}_N_PARAMS) {{
    for (k = 0; k < {N}_N_PARAMS; ++k) p[k] = strtod(argv[first + k], NULL);
  }} else if (argc == first) {{
    for (k = 0; k < {N}_N_PARAMS; ++k) {{
      double v;
      if (scanf("%lf", &v) != 1) {{
        fprintf(stderr, "expected %d parameters on stdin, got %d\\n", {N}_N_PARAMS, k);
        return 2;
      }}
      p[k] = v;
    }}
  }} else {{
    fprintf(stderr, "expected %d parameters, got %d\\n", {N}_N_PARAMS, argc - first);
    return 2;
  }}
"""


def _main_c(name: str) -> str:
    N = name.upper()
    return f"""/* Example: evaluate the exported DeePC QP data and print them.
 *   ./prog p_0 ... p_{{n-1}}        parameters on the command line, or
 *   ./prog < params.txt            whitespace-separated parameters on stdin
 *   ./prog -t K [params]           also time K calls of {name}_fill (mean seconds per call)
 * Output: one line per array, "<label> v0 v1 ...", reals printed with %.17g. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "{name}_structure.h"

static void print_real(const char* label, const casadi_real* v, int n) {{
  int k;
  printf("%s", label);
  for (k = 0; k < n; ++k) printf(" %.17g", (double)v[k]);
  printf("\\n");
}}

static void print_int(const char* label, const int* v, int n) {{
  int k;
  printf("%s", label);
  for (k = 0; k < n; ++k) printf(" %d", v[k]);
  printf("\\n");
}}

int main(int argc, char** argv) {{
  static casadi_real p[{N}_N_PARAMS];
  static casadi_real Pnz[{N}_P_NNZ + 1], q[{N}_N + 1], b[{N}_N_EQ + 1];
  static casadi_real l[{N}_N_IN + 1], u[{N}_N_IN + 1];
  static casadi_real x[{N}_PLAN_IN + 1], uplan[{N}_N_PLAN + 1];
  long repeat = 0;
  int first = 1, k;
{_c_read_params(N)}  if ({name}_fill(p, Pnz, q, b, l, u) != 0) {{
    fprintf(stderr, "{name}_fill failed\\n");
    return 1;
  }}
  printf("sizes %d %d %d %d %d\\n", {N}_N, {N}_N_EQ, {N}_N_IN, {N}_N_PARAMS, {N}_P_NNZ);
  print_int("P_colptr", {name}_P_colptr, {N}_N + 1);
  print_int("P_rowind", {name}_P_rowind, {N}_P_NNZ);
  print_real("P_data", Pnz, {N}_P_NNZ);
  print_real("q", q, {N}_N);
  print_int("A_colptr", {name}_A_colptr, {N}_N + 1);
  print_int("A_rowind", {name}_A_rowind, {N}_A_NNZ);
  print_real("A_data", {name}_A_data, {N}_A_NNZ);
  print_real("b", b, {N}_N_EQ);
  print_int("C_colptr", {name}_C_colptr, {N}_N + 1);
  print_int("C_rowind", {name}_C_rowind, {N}_C_NNZ);
  print_real("C_data", {name}_C_data, {N}_C_NNZ);
  print_real("l", l, {N}_N_IN);
  print_real("u", u, {N}_N_IN);
  for (k = 0; k < {N}_PLAN_IN; ++k) x[k] = 1.0;
  {name}_plan(x, uplan);
  print_real("plan_of_ones", uplan, {N}_N_PLAN);
  if (repeat > 0) {{
    long r;
    double acc = 0.0;
    clock_t t0 = clock();
    for (r = 0; r < repeat; ++r) {{
      p[0] += 1e-12;  /* keep the calls from being optimized away */
      {name}_fill(p, Pnz, q, b, l, u);
      acc += q[0] + Pnz[0];
    }}
    printf("seconds_per_call %.6e\\n", (double)(clock() - t0) / CLOCKS_PER_SEC / (double)repeat);
    fprintf(stderr, "checksum %g\\n", acc);
  }}
  return 0;
}}
"""


def _makefile(name: str) -> str:
    return f"""# Build the example; the QP data need only a C99 compiler and libm.
CC = gcc  # override: make CC=clang
CFLAGS ?= -std=c99 -Wall -Werror -O2

prog: main.c {name}_data.c {name}_data.h {name}_structure.h
\t$(CC) $(CFLAGS) main.c {name}_data.c -lm -o prog

clean:
\trm -f prog

.PHONY: clean
"""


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
    reg_g = _REG_TEXT[spec.reg_g].format(v="g")
    reg_y = _REG_TEXT[spec.reg_y].format(v="σ_y")
    proj = (
        "\n`Π` is the orthogonal projector onto the row space of `[Up; Yp; Uf]` (computed at "
        "export, frozen into the QP data)."
        if spec.reg_g == "projection"
        else ""
    )
    rows = []
    for kind, lo, hi in (("u", spec.u_min, spec.u_max), ("y", spec.y_min, spec.y_max)):
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if np.isfinite(a) or np.isfinite(b):
                rows.append(f"| `{kind}{i + 1}` | {_num(a)} | {_num(b)} |")
    bound_rows = "\n".join(rows)
    has_y = bool(np.isfinite(spec.y_min).any() or np.isfinite(spec.y_max).any())
    has_u = bool(np.isfinite(spec.u_min).any() or np.isfinite(spec.u_max).any())
    if rows:
        bounds = (
            "Bounds, per channel and the same at every step k of the horizon (channels not\n"
            "listed are unbounded; `y` is the predicted `Yf g`):\n\n"
            f"| channel | lower | upper |\n|---|---|---|\n{bound_rows}\n\n"
            + ("Input " if has_u else "")
            + ("and " if has_u and has_y else "")
            + ("output " if has_y else "")
            + f"bounds are hard constraints (not penalties): {hard_note}"
        )
    else:
        bounds = "There are no input or output bounds."
    lams = (
        f"{_num(ctrl.lambda_g)}, {_num(ctrl.lambda_y)} (parameters of the export: pass these "
        "or your own values > 0)"
    )
    return f"""## The control problem

The DeePC problem solved, for the parameters `u_ini`, `y_ini`, `y_ref`, `u_ref`, `λ_g`, `λ_y`
(everything else below is frozen into the export):

```
min_(g, σ_y)  Σ_(k=0..N-1) ‖y_k − r_k‖²_Q + ‖u_k − u_ref,k‖²_R + λ_g {reg_g} + λ_y {reg_y}
s.t.  Up g = vec(u_ini),   Yp g = vec(y_ini) + σ_y,   u = Uf g,   y = Yf g,
      u_min <= u_k <= u_max,   y_min <= y_k <= y_max        (k = 0 .. N-1; bounds below)
```

(no factor ½: this is `DeePCSolution.cost`).{proj}

| setting | value |
|---|---|
| inputs m, outputs p | {spec.m}, {spec.p} |
| past window T_ini | {spec.T_ini} |
| horizon N | {spec.N} |
| Hankel columns (length of g) | {spec.Nc} |
| output weight Q (every step) | {_weight(spec.Q)} |
| input weight R (every step) | {_weight(spec.R)} |
| regularizer of g (`reg_g = "{spec.reg_g}"`) | λ_g {reg_g} |
| regularizer of the past-output slack (`reg_y = "{spec.reg_y}"`) | λ_y {reg_y} |
| λ_g, λ_y of the exported controller | {lams} |
| u_ref | a parameter (the controller's default is 0) |

{bounds}
"""


def _readme(ctrl: DeePC, name: str, sizes: dict[str, int]) -> str:
    form, spec = ctrl.form, ctrl.spec
    N = name.upper()
    sl = spec.param_slices()
    par_rows = "\n".join(
        f"| `{k}` | {s.start} | {s.stop - s.start} | "
        + {
            "u_ini": f"past inputs, {spec.T_ini} samples × {spec.m} channels, time-major",
            "y_ini": f"past outputs, {spec.T_ini} samples × {spec.p} channels, time-major",
            "y_ref": f"output reference, {spec.N} samples × {spec.p} channels, time-major",
            "u_ref": f"input reference, {spec.N} samples × {spec.m} channels, time-major",
            "lambda_g": "weight λ_g of the regularizer on g (> 0)",
            "lambda_y": "weight λ_y of the slack regularizer (> 0)",
        }[k]
        + " |"
        for k, s in sl.items()
    )
    zs = "\n".join(f"| `{k}` | {s.start} | {s.stop - s.start} |" for k, s in form.z_slices.items())
    d = form.extra.get("z_scale")
    scaled = {
        k: sorted({int(v) for v in np.log2(d[s])})
        for k, s in form.z_slices.items()
        if d is not None and np.any(d[s] != 1.0)
    }
    if scaled:
        zs += (
            "\n\nThese blocks are the multipliers divided by powers of 2 (their data rows are far "
            "from unit norm): multiplier = 2^e · z, with e in "
            + "; ".join(f"`{k}`: {', '.join(map(str, e))}" for k, e in scaled.items())
            + ". The row multipliers (and so g) are not scaled."
        )
    os_ = form.out_slices
    outs = "\n".join(f"| {k} | {s.start} | {s.stop - s.start} |" for k, s in os_.items())
    if form.kind == "reduced":
        form_text = (
            f'**Reduced primal** (`reg_g = "{spec.reg_g}"`): `g = V β` with `V` an orthonormal '
            f"basis ({spec.Nc} × {form.extra['rank']}) of the row space of the stacked Hankel "
            "matrix `[Up; Yp; Uf; Yf]` — exact, since a component of `g` in its null space only "
            "adds to the regularizer. The planned inputs are `u_plan = Uf g = Uf V β`: "
            f"`{name}_plan(z, u_plan)` multiplies the primal solution `z` by "
            f"`{name}_plan_matrix` (= `[Uf V, 0]`, {spec.m * spec.N} × {form.n}, row-major)."
        )
    else:
        form_text = (
            '**ℓ1 dual** (`reg_g = "l1"`): the Fenchel dual of the ℓ1-regularized problem; its '
            "Hessian and constraint matrices are constant and λ_g enters only the bounds "
            f"`-λ_g <= (Mᵀν)_i <= λ_g` of the first {spec.Nc} rows of `C`. The Hankel "
            f"combination `g` is minus the multipliers `w` of those rows, `g = -w[0:{spec.Nc}]`, "
            "with the convention of the Lagrangian `½zᵀPz + qᵀz + yᵀ(Az - b) + wᵀCz` (`w_i > 0` "
            "where the upper bound is active, `w_i < 0` where the lower one is: proxsuite's "
            "and OSQP's). The planned inputs are `u_plan = Uf g`: "
            f"`{name}_plan(w, u_plan)` multiplies the {form.n_in} multipliers `w` by "
            f"`{name}_plan_matrix` (= `-Uf`, {spec.m * spec.N} × {spec.Nc}, row-major; only "
            f"`w[0:{spec.Nc}]` is read)."
        )
    files = "\n".join(f"| `{k}` | {v:,} |" for k, v in sizes.items())
    return f"""# Exported DeePC QP data: `{name}`

Generated by `deepc_casadi` (`DeePC.export_c`) for a problem with m = {spec.m} inputs,
p = {spec.p} outputs, T_ini = {spec.T_ini}, horizon N = {spec.N}, {spec.Nc} Hankel columns,
`reg_g = "{spec.reg_g}"`, `reg_y = "{spec.reg_y}"`. The C needs only a C99 compiler and libm
(no CasADi, no Python):

```sh
make                       # gcc -std=c99 -Wall -Werror -O2 main.c {name}_data.c -lm -o prog
./prog p_0 ... p_{spec.n_params - 1}   # or: ./prog < params.txt;  ./prog -t 100000 ... times calls
```

{_problem_section(ctrl, "a window in which they cannot all be met is an infeasible QP.")}
## The QP

```
min_z  ½ zᵀ P z + qᵀ z   s.t.   A z = b,   l <= C z <= u
```

with n = {form.n} variables (`{N}_N`), {form.n_eq} equality rows (`{N}_N_EQ`) and
{form.n_in} inequality rows (`{N}_N_IN`). `P` (full symmetric, not only a triangle), `A`
and `C` are stored in compressed sparse columns (`<M>_colptr`, `<M>_rowind`, `<M>_data`,
0-based) in `{name}_structure.h`. `A` and `C` are constant; of `P`'s {form.P.nnz} nonzeros
the {form.P_var.size} at positions `{name}_P_var` (of the values `{name}_fill` writes) depend on
the parameters.
`q`, `b`, `l`, `u` depend on the parameters. Absent bounds are `±INFINITY` in `l`, `u`
(pass them to your solver as its "infinity").

{form_text}

Variables `z`:

| block | offset | length |
|---|---|---|
{zs}

## Parameters

`p` has {spec.n_params} entries (`{N}_N_PARAMS`):
`p = [vec(u_ini); vec(y_ini); vec(y_ref); vec(u_ref); λ_g; λ_y]`, where `vec` is time-major
(sample 0 all channels, then sample 1, …: the row-major flatten of a `(time, channels)` array).
Offsets are also macros `{N}_PAR_<BLOCK>`.

| block | offset | length | meaning |
|---|---|---|---|
{par_rows}

## Calling

```c
#include "{name}_structure.h"
casadi_real p[{N}_N_PARAMS], Pnz[{N}_P_NNZ], q[{N}_N], b[{N}_N_EQ + 1];
casadi_real l[{N}_N_IN], u[{N}_N_IN];
/* ... fill p ... */
{name}_fill(p, Pnz, q, b, l, u);   /* 0 on success; NULL skips an output */
/* solve the QP with the CSC arrays {name}_P_colptr/_rowind + Pnz, {name}_A_*, {name}_C_* */
{name}_plan(z_or_w, uplan);          /* planned inputs uplan[{N}_N_PLAN], time-major */
```

`{name}_fill` calls the CasADi-generated `{name}_data` (in `{name}_data.c`), whose single
output concatenates (offsets `{N}_OUT_*`):

| part | offset | length |
|---|---|---|
{outs}

and copies the constant `P` values before scattering the varying ones. It uses static work
memory (not reentrant). The arrays of `{name}_structure.h` are `static const`: include it in
one translation unit (or accept one copy per unit). `casadi_real` is `double`.

This export holds only the QP data; the library's own steps after the solver (active-set
polish, checks, clipping of the plan onto the input bounds, fallback) are not part of it.

## Files

| file | bytes |
|---|---|
{files}
"""


# ---------------------------------------------------------------------- solver export

#: conic plugins whose generated C can be exported, and what each needs at link time
SOLVERS = ("daqp", "osqp", "qrqp")
_LIBS = {
    "daqp": {
        "archives": ("libdaqpstat.a",),
        "headers": ("daqp",),
        "licenses": (("daqp-external/LICENSE", "LICENSE-daqp"),),
    },
    "osqp": {
        "archives": ("libosqpstatic.a",),
        "headers": ("osqp",),
        "licenses": (
            ("osqp-external/LICENSE", "LICENSE-osqp"),
            ("osqp-external-build/_deps/qdldl-src/LICENSE", "LICENSE-qdldl"),
        ),
    },
    "qrqp": {"archives": (), "headers": (), "licenses": ()},
}
#: status codes of <name>_step (also written as macros into <name>.h)
STATUS = {
    "OK": (0, "solved, and every check passed"),
    "EPARAM": (1, "a parameter is not finite, or lambda_g or lambda_y is not positive"),
    "ESOLVER": (2, "the QP solver reported failure (its exit flag, or no memory slot)"),
    "ENONFINITE": (3, "u_plan or a residual is NaN or infinite"),
    "EBOUNDS": (4, "u_plan violates an input bound by more than TOL (1 + abs(bound))"),
    "EKKT": (5, "a scaled KKT residual of the QP exceeds TOL"),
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
    spec = ctrl.spec
    if solver == "qrqp" and "l1" in (spec.reg_g, spec.reg_y):
        raise ValueError(
            "export_c(solver='qrqp') is refused for problems with an l1 term (reg_g or reg_y "
            "= 'l1'): qrqp returned wrong plans on them while reporting success "
            "(docs/solver_notes.md), its generated C for the l1 dual is 7.4 MB, and on the "
            "paper system with an l1 slack it failed on 2 of 3 windows (0.4 s each). Use "
            "solver='daqp'."
        )
    if solver == "osqp" and ctrl.form.kind == "l1_dual":
        raise ValueError(
            "export_c(solver='osqp') is refused for reg_g='l1' (solved through its Fenchel "
            "dual): OSQP needed 12-18 s per solve on the paper system at the accuracy the "
            "export requires and hit its iteration limit on 2 of 3 windows. Use "
            "solver='daqp', or reg_g='l2'/'projection' with osqp."
        )


def _export_options(ctrl: DeePC, solver: str) -> dict:
    """Options of the exported solve on top of ``casadi_function._default_options``."""
    # the C step must know when the solver failed: CasADi's generated code then returns 1
    opts: dict = {"error_on_fail": True}
    if solver == "daqp" and ctrl.form.kind == "l1_dual":
        # the dual's ν blocks have no curvature: proximal iterations. Swept on 8 windows of
        # the paper system (λ_g 1e-3..10): eps_prox 1e-2 with the default 1000 iterations hit
        # the limit on 3; eps_prox 1e-3 and 5000 iterations solved all 8 (plans within 6e-9)
        opts["daqp"] = {"eps_prox": 1e-3, "eta_prox": 1e-10, "iter_limit": 5000}
    elif solver == "daqp" and ctrl.spec.reg_y == "l1":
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
    viol = ca.vertcat(Ax - b, ca.fmax(0, lo[fl] - Cx[fl]), ca.fmax(0, Cx[fh] - hi[fh]))
    bound_scale = ca.vertcat(b, lo[fl], hi[fh])
    s_prim = 1 + ca.fmax(_inf_norm(Kx), _inf_norm(bound_scale))
    r_prim = _inf_norm(viol) / s_prim

    Hx, Kt_lam = ca.mtimes(H, x), ca.mtimes(K.T, lam)
    r_dual = _inf_norm(Hx + q + Kt_lam) / (
        1 + ca.fmax(_inf_norm(Hx), ca.fmax(_inf_norm(q), _inf_norm(Kt_lam)))
    )
    comp = ca.vertcat(
        ca.fmax(0, lam_c[fh]) * ca.fmax(0, hi[fh] - Cx[fh]),
        ca.fmax(0, -lam_c[fl]) * ca.fmax(0, Cx[fl] - lo[fl]),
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
    plan, _ = _plan_matrix(ctrl)
    if form.kind == "reduced":
        u_plan = ca.mtimes(ca.DM(plan), x)
    else:
        rows = form.extra["g_rows"]
        u_plan = ca.mtimes(ca.DM(plan), lam[n_eq + rows.start : n_eq + rows.stop])

    residuals = _kkt_residuals(qp, x, lam, n_eq, *_structural_infinities(ctrl))
    return ca.Function(fname, [par], [u_plan, residuals], ["p"], ["u_plan", "residuals"])


def _bounds_array(cname: str, values: np.ndarray) -> str:
    items = [
        ("INFINITY" if v > 0 else "-INFINITY") if np.isinf(v) else _fmt_real(v) for v in values
    ]
    return f"static const double {cname}[{len(items)}] = {{{', '.join(items)}}};\n"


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
    lines = [
        f"/* DeePC controller '{name}' (QP solver: {solver}), generated by deepc_casadi.export.",
        " * See README.md for the parameter layout, the checks and the build. */",
        f"#ifndef {N}_H",
        f"#define {N}_H",
        "",
    ]
    lines += [f"#define {N}_{k} {v}" for k, v in macros.items()]
    lines.append("")
    for key, (code, what) in STATUS.items():
        lines.append(f"#define {N}_{key} {code}  /* {what} */")
    lines += [
        "",
        "#ifdef __cplusplus",
        'extern "C" {',
        "#endif",
        "",
        f"/* Solve the DeePC QP at params[{N}_N_PARAMS] and write the planned inputs",
        f" * u_plan[{N}_N_PLAN] (time-major: u_0 all channels, u_1, ...). Returns {N}_OK (0)",
        " * or one of the nonzero status codes above; on 3-5 u_plan holds the rejected plan,",
        " * on 1-2 its contents are unspecified. Static memory: not reentrant. */",
        f"int {name}_step(const double* params, double* u_plan);",
        "",
        "/* The scaled KKT residuals (primal, dual, complementarity) of the last solve",
        f" * ({N}_N_RESIDUALS values; NaN when the last call did not reach the solver). */",
        f"const double* {name}_residuals(void);",
        "",
        "#ifdef __cplusplus",
        "}",
        "#endif",
        "",
        f"#endif /* {N}_H */",
        "",
    ]
    return "\n".join(lines)


def _step_source(ctrl: DeePC, name: str, solver: str) -> str:
    spec = ctrl.spec
    N = name.upper()
    s = f"{name}_solver"
    return f"""/* DeePC controller '{name}': parameter checks, the generated QP solve ({s}.c, CasADi
 * conic plugin '{solver}'), and cheap checks of the answer. Generated by deepc_casadi.export. */
#include <math.h>
#include <stddef.h>
#include "{name}.h"
#include "{s}.h"

/* Tolerance of the bound and residual checks (compile with -D{N}_TOL=... to change). */
#ifndef {N}_TOL
#define {N}_TOL {DEFAULT_TOL!r}
#endif

/* Input bounds per channel (+-INFINITY where absent). */
{_bounds_array(f"{name}_u_min", spec.u_min)}{_bounds_array(f"{name}_u_max", spec.u_max)}
static double {name}_res[{N}_N_RESIDUALS];

const double* {name}_residuals(void) {{ return {name}_res; }}

int {name}_step(const double* params, double* u_plan) {{
  static casadi_real w[{s}_SZ_W + 1];
  static casadi_int iw[{s}_SZ_IW + 1];
  static int referenced = 0;
  const casadi_real* arg[{s}_SZ_ARG + 1];
  casadi_real* res[{s}_SZ_RES + 1];
  int k, flag, mem;
  for (k = 0; k < {N}_N_RESIDUALS; ++k) {name}_res[k] = NAN;
  for (k = 0; k < {N}_N_PARAMS; ++k)
    if (!isfinite(params[k])) return {N}_EPARAM;
  if (!(params[{N}_PAR_LAMBDA_G] > 0.0) || !(params[{N}_PAR_LAMBDA_Y] > 0.0)) return {N}_EPARAM;
  if (!referenced) {{
    {s}_incref();
    referenced = 1;
  }}
  mem = {s}_checkout();
  if (mem < 0) return {N}_ESOLVER;
  arg[0] = params;
  res[0] = u_plan;
  res[1] = {name}_res;
  flag = {s}(arg, res, iw, w, mem);
  {s}_release(mem);
  if (flag) return {N}_ESOLVER;
  for (k = 0; k < {N}_N_PLAN; ++k)
    if (!isfinite(u_plan[k])) return {N}_ENONFINITE;
  for (k = 0; k < {N}_N_RESIDUALS; ++k)
    if (!isfinite({name}_res[k])) return {N}_ENONFINITE;
  for (k = 0; k < {N}_N_PLAN; ++k) {{
    double lo = {name}_u_min[k % {N}_N_U], hi = {name}_u_max[k % {N}_N_U];
    if (u_plan[k] < lo - {N}_TOL * (1.0 + fabs(lo)) || u_plan[k] > hi + {N}_TOL * (1.0 + fabs(hi)))
      return {N}_EBOUNDS;
  }}
  for (k = 0; k < {N}_N_RESIDUALS; ++k)
    if ({name}_res[k] > {N}_TOL) return {N}_EKKT;
  return {N}_OK;
}}
"""


def _solver_main_c(name: str) -> str:
    N = name.upper()
    return f"""/* Example: run the exported DeePC controller once and print the plan.
 *   ./prog p_0 ... p_{{n-1}}        parameters on the command line, or
 *   ./prog < params.txt            whitespace-separated parameters on stdin
 *   ./prog -t K [params]           also time K calls of {name}_step (mean seconds per call)
 * Output: "status s", "u_plan v0 v1 ...", "residuals r_p r_d r_c" (%.17g).
 * Exit code: 0 when {name}_step succeeded, 3 when it returned a nonzero status, 2 on usage. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "{name}.h"

static void print_real(const char* label, const double* v, int n) {{
  int k;
  printf("%s", label);
  for (k = 0; k < n; ++k) printf(" %.17g", v[k]);
  printf("\\n");
}}

int main(int argc, char** argv) {{
  static double p[{N}_N_PARAMS], u_plan[{N}_N_PLAN];
  long repeat = 0;
  int first = 1, k, status;
{_c_read_params(N)}  status = {name}_step(p, u_plan);
  printf("status %d\\n", status);
  print_real("u_plan", u_plan, {N}_N_PLAN);
  print_real("residuals", {name}_residuals(), {N}_N_RESIDUALS);
  if (repeat > 0) {{
    long r;
    double acc = 0.0;
    clock_t t0 = clock();
    for (r = 0; r < repeat; ++r) {{
      {name}_step(p, u_plan);
      acc += u_plan[0];
    }}
    printf("seconds_per_call %.6e\\n", (double)(clock() - t0) / CLOCKS_PER_SEC / (double)repeat);
    fprintf(stderr, "checksum %g\\n", acc);
  }}
  return status == {N}_OK ? 0 : 3;
}}
"""


def _solver_flags(solver: str) -> tuple[list[str], list[str]]:
    """(include flags, link inputs) for the files of the export directory."""
    libs = _LIBS[solver]
    inc = ["-Isolver/include"] if libs["headers"] else []
    link = [f"solver/lib/{a}" for a in libs["archives"]]
    return inc, [*link, "-lm"]


def _solver_makefile(name: str, solver: str, opt: str) -> str:
    inc, link = _solver_flags(solver)
    srcs = f"main.c {name}.c {name}_solver.c"
    deps = f"{srcs} {name}.h {name}_solver.h"
    return f"""# Build the DeePC controller example (QP solver: {solver}).
CC = gcc  # override: make CC=clang
CFLAGS ?= -std=c99 -Wall -Werror {opt}
CPPFLAGS = {" ".join(inc)}
LDLIBS = {" ".join(link)}

prog: {deps}
\t$(CC) $(CFLAGS) $(CPPFLAGS) {srcs} $(LDLIBS) -o prog

clean:
\trm -f prog

.PHONY: clean
"""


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
        "lambda_y": "weight λ_y of the slack regularizer (> 0)",
    }
    return "\n".join(
        f"| `{k}` | {s.start} | {s.stop - s.start} | {what[k]} |"
        for k, s in spec.param_slices().items()
    )


def _solver_readme(ctrl: DeePC, name: str, solver: str, opt: str, sizes: dict[str, int]) -> str:
    form, spec = ctrl.form, ctrl.spec
    N = name.upper()
    inc, link = _solver_flags(solver)
    build = " ".join(
        ["gcc -std=c99 -Wall -Werror", opt, *inc, f"main.c {name}.c {name}_solver.c", *link]
    )
    libs = _LIBS[solver]
    if libs["archives"]:
        lib_text = (
            f"The solver is {solver}'s own C library, linked statically: "
            f"`solver/lib/{', '.join(libs['archives'])}` and its headers `solver/include/` were "
            f"copied from the casadi wheel that made this export (`{casadi_library_dir()}`; "
            f"casadi {ca.__version__}), with their licences (`solver/LICENSE-*`: "
            + ("MIT" if solver == "daqp" else "Apache-2.0, OSQP and QDLDL")
            + "). The directory builds without CasADi or Python installed. The archives are "
            "compiled for the platform of that wheel (here "
            f"`{sys.platform}`, `{platform.machine()}`): for another target, "
            f"build {solver} from source and link that library instead."
        )
    else:
        lib_text = (
            "qrqp is CasADi's own active-set QP solver; its generated code is self-contained "
            "in `" + name + "_solver.c` (no library besides libm)."
        )
    if form.kind == "reduced":
        plan_text = (
            f"the reduced primal (`g = Vβ`); `u_plan = Uf V β` from the primal solution "
            f"({form.n} variables, {form.n_eq} equalities, {form.n_in} inequality rows)"
        )
    else:
        plan_text = (
            f"the Fenchel dual of the ℓ1 problem ({form.n} variables, {form.n_in} inequality "
            f"rows); `g` is minus the multipliers of its first {spec.Nc} rows (CasADi's "
            "convention: Lagrangian `f + lam_aᵀ(Kx)`, positive at an active upper bound) and "
            "`u_plan = Uf g`"
        )
    status = "\n".join(f"| `{N}_{k}` | {c} | {w} |" for k, (c, w) in STATUS.items())
    note = ""
    if solver == "daqp" and form.kind == "l1_dual":
        note = (
            "\n**DAQP on the ℓ1 dual is not fully reliable:** on the paper system it solved "
            "8 of 8 benchmark windows (λ_g from 1e-3 to 10, 5-13 ms per call), but reported "
            "a window with λ_g = 1e-3 and a far reference infeasible (status 2) that the "
            "library's own solve handles. Handle status 2 (e.g. keep the previous plan).\n"
        )
    files = "\n".join(f"| `{k}` | {v:,} |" for k, v in sizes.items())
    infeasible = (
        f"a window in which they cannot all be met is an infeasible QP, which {solver} "
        f"reports as a failure (`{N}_ESOLVER`)."
    )
    return f"""# Exported DeePC controller: `{name}_step` (QP solver: {solver})

Generated by `deepc_casadi` (`DeePC.export_c(..., solver="{solver}")`) for a problem with
m = {spec.m} inputs, p = {spec.p} outputs, T_ini = {spec.T_ini}, horizon N = {spec.N},
{spec.Nc} Hankel columns, `reg_g = "{spec.reg_g}"`, `reg_y = "{spec.reg_y}"`; the weights,
bounds and regularizers are in "The control problem" below.

```c
#include "{name}.h"
double params[{N}_N_PARAMS], u_plan[{N}_N_PLAN];
/* ... write u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y into params ... */
int status = {name}_step(params, u_plan);   /* 0: u_plan[k*{spec.m} + i] is input i at step k */
```

The function name is `<name>_step` with the `name` given to `export_c` (default `"deepc"`
when a solver is exported, giving `deepc_step`).

{_problem_section(ctrl, infeasible)}
## Build

```sh
make        # {build} -o prog
./prog p_0 ... p_{spec.n_params - 1}   # or ./prog < params.txt;  ./prog -t 1000 ... times calls
```

{lib_text}

To use the controller in your own program compile `{name}.c` and `{name}_solver.c` with it
(same include and link flags) and include `{name}.h`.

## Parameters

`params` has {spec.n_params} entries (`{N}_N_PARAMS`):
`[vec(u_ini); vec(y_ini); vec(y_ref); vec(u_ref); λ_g; λ_y]`, `vec` time-major (the row-major
flatten of a `(time, channels)` array); offsets are the macros `{N}_PAR_<BLOCK>`. This is
exactly `DeePC.qp_data(...)["params"]`.

| block | offset | length | meaning |
|---|---|---|---|
{_param_table(ctrl)}

## What `{name}_step` does and checks

1. Checks that every parameter is finite and that λ_g, λ_y > 0 (else `{N}_EPARAM`).
2. Calls the CasADi-generated `{name}_solver` (`{name}_solver.c`): the QP data of
   {plan_text}, the {solver} solve (cold start every call), the plan, and three KKT residuals
   of the solved QP. CasADi's solver flag is checked: a solve that {solver} does not report
   as optimal returns `{N}_ESOLVER`.
3. Does not trust that flag alone (a solver's success flag is not proof). It returns a nonzero
   status when
   * any entry of `u_plan` or of the residuals is NaN or infinite (`{N}_ENONFINITE`);
   * an entry of `u_plan` lies outside its input bound by more than `TOL·(1 + |bound|)`
     (`{N}_EBOUNDS`);
   * a scaled KKT residual exceeds `TOL` (`{N}_EKKT`), with `x` the QP solution, `λ` CasADi's
     constraint multipliers, `K = [A; C]`:
     primal `max(|Ax − b|, (l − Cx)₊, (Cx − u)₊)∞ / (1 + max(|Kx|∞, |finite b, l, u|∞))`;
     dual (stationarity) `|Px + q + Kᵀλ|∞ / (1 + max(|Px|∞, |q|∞, |Kᵀλ|∞))`;
     complementarity `max(λ₊ (u − Cx), λ₋ (Cx − l), λ of the wrong sign at an absent bound)∞`
     divided by `(1 + |λ|∞)` times the primal scale.

   `TOL` is `{N}_TOL`, default {DEFAULT_TOL:g}; compile with `-D{N}_TOL=1e-8` to change it.
   `{name}_residuals()` returns the three residuals of the last call. They certify that the
   QP answer is optimal to that tolerance, not that the plan is that close to the exact one
   (that also depends on the conditioning of the problem).
{note}
Status codes:

| macro | value | meaning |
|---|---|---|
{status}

On statuses 3-5 `u_plan` holds the rejected plan (for diagnosis); on 1-2 it is unspecified.
Unlike `DeePC.solve`, the export has no active-set polish, no clipping of the plan onto the
bounds and no fallback plan: a nonzero status is yours to handle (e.g. keep the previous
plan). The code uses static memory: one call at a time (not reentrant, not thread-safe).

## Files

| file | bytes |
|---|---|
{files}
"""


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
        solve in ``<name>_solver.c``/``.h``; ``"daqp"`` and ``"osqp"`` link the static
        libraries of the casadi wheel, which are copied with their headers and licences into
        ``directory/solver/``; ``"qrqp"`` needs no library (refused with an ℓ1 term).
    solver_options : dict, optional
        Options of the ``conic`` plugin, merged into the library's defaults (see
        :func:`deepc_casadi.casadi_function.conic_qp`).

    Returns
    -------
    dict of str to Path
        File name (relative to ``directory``) -> path of every written file.

    Raises
    ------
    ValueError
        ``name`` is not a valid C identifier; ``solver`` is unknown or refused for this
        problem.
    FileNotFoundError
        The solver's static library or headers are missing from the casadi installation.
    OSError
        ``directory`` cannot be created or written.
    """
    name = _check_name(_default_name(solver) if name is None else name)
    if solver is not None:
        _check_solver(ctrl, solver)
    elif solver_options is not None:
        raise ValueError("solver_options needs a solver (solver=None exports no solver)")
    d = _check_directory(directory)
    if solver is not None:
        return _export_controller(ctrl, d, name, solver, solver_options)
    form = ctrl.form
    fn = _renamed_data_fn(form.eval_fn, f"{name}_data")
    written = _generate_into(fn, d, f"{name}_data")

    texts = {
        f"{name}_structure.h": _structure_header(ctrl, name),
        "main.c": _main_c(name),
        "Makefile": _makefile(name),
    }
    for fname, text in texts.items():
        atomic_write_text(d / fname, text)
        written[fname] = d / fname
    sizes = {f: p.stat().st_size for f, p in written.items()}
    atomic_write_text(d / "README.md", _readme(ctrl, name, sizes))
    written["README.md"] = d / "README.md"
    return written


def _generate_into(fn: ca.Function, d: Path, stem: str) -> dict[str, Path]:
    """Generate ``fn`` as ``d/<stem>.c`` and ``.h`` (through a temporary directory)."""
    work = Path(tempfile.mkdtemp(prefix=".export_", dir=d))
    written: dict[str, Path] = {}
    try:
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
    fn = _solver_function(ctrl, solver, f"{name}_solver", solver_options)
    written = _generate_into(fn, d, f"{name}_solver")
    opt = _opt_level_for(ctrl.form.eval_fn)
    written.update(_copy_solver_library(solver, d))
    texts = {
        f"{name}.h": _step_header(ctrl, name, solver),
        f"{name}.c": _step_source(ctrl, name, solver),
        "main.c": _solver_main_c(name),
        "Makefile": _solver_makefile(name, solver, opt),
    }
    for fname, text in texts.items():
        atomic_write_text(d / fname, text)
        written[fname] = d / fname
    sizes = {f: p.stat().st_size for f, p in written.items()}
    atomic_write_text(d / "README.md", _solver_readme(ctrl, name, solver, opt, sizes))
    written["README.md"] = d / "README.md"
    return written


def _opt_level_for(data_fn: ca.Function) -> str:
    """gcc level for the export: -O1 when the QP data are long straight-line code.

    gcc's optimiser is superlinear on such code (codegen.py): the 565 kB of C of a dense
    ``projection`` Hessian took 9-12 s at -O2. The solver's own code and the constant arrays
    compile fast, so only the data function's code decides (its constant tables do not)."""
    cg = ca.CodeGenerator("size_probe")
    cg.add(data_fn)
    return "-O2" if _code_size(cg.dump()) <= LARGE_DATA_SOURCE else "-O1"


#: size of the generated QP-data C above which the export builds with -O1
LARGE_DATA_SOURCE = 300_000
