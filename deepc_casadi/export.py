"""Export of a built DeePC problem as standalone C (DESIGN §5.5).

:func:`export_c` writes, into one directory,

* ``<name>_data.c`` / ``<name>_data.h`` — CasADi-generated C of ``p -> [P(p) varying nonzeros;
  q(p); b(p); l(p); u(p)]`` (the function ``form.data_fn``, renamed ``<name>_data``);
* ``<name>_structure.h`` — the constant structure as C arrays (CSC patterns and values of
  ``P``, ``A``, ``C``, the positions of the varying nonzeros of ``P``, the sizes, the output
  layout) and two ``static inline`` helpers: ``<name>_fill`` (parameters -> ``P`` nonzeros,
  ``q``, ``b``, ``l``, ``u``) and ``<name>_plan`` (QP answer -> planned inputs);
* ``main.c`` (a small command-line example), ``Makefile`` and ``README.md``.

The C needs neither CasADi nor Python: ``gcc -std=c99 -Wall -Werror -O2 main.c <name>_data.c
-lm`` builds the example. No QP solver is exported yet (``solver`` must be ``None``).
"""

from __future__ import annotations

import keyword
import os
import re
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .codegen import generate_source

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


def _write(path: Path, text: str) -> None:
    """Write through a temporary file in the same directory and rename (atomic on POSIX)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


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
    p = ca.SX.sym("p", fn.numel_in(0))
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
        what = "constant values (P_var entries: value at p = 0)" if mat_name == "P" else "values"
        lines.append(_c_array("casadi_real", f"{name}_{mat_name}_data", M.data, what))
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
 * P_data[{N}_P_NNZ] (CSC values of P), q[{N}_N], b[{N}_N_EQ], l[{N}_N_IN], u[{N}_N_IN];
 * any output pointer may be NULL. Returns 0 on success. Uses static work memory: not
 * reentrant (one call at a time). */
static inline int {name}_fill(const casadi_real* p, casadi_real* P_data, casadi_real* q,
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
  if (P_data) {{
    for (k = 0; k < {N}_P_NNZ; ++k) P_data[k] = {name}_P_data[k];
    for (k = 0; k < {N}_P_NVAR; ++k) P_data[{name}_P_var[k]] = out[{N}_OUT_P + k];
  }}
  if (q) for (k = 0; k < {N}_N; ++k) q[k] = out[{N}_OUT_Q + k];
  if (b) for (k = 0; k < {N}_N_EQ; ++k) b[k] = out[{N}_OUT_B + k];
  if (l) for (k = 0; k < {N}_N_IN; ++k) l[k] = out[{N}_OUT_L + k];
  if (u) for (k = 0; k < {N}_N_IN; ++k) u[k] = out[{N}_OUT_U + k];
  return 0;
}}

/* Planned inputs u_plan[{N}_N_PLAN] (time-major) from the QP answer x[{N}_PLAN_IN]:
 * reduced form: x = z (primal solution); l1 dual: x = the multipliers w of the C rows
 * (w > 0 at an active upper bound), of which the first {N}_NC give g = -w. */
static inline void {name}_plan(const casadi_real* x, casadi_real* u_plan) {{
  int i, j;
  for (i = 0; i < {N}_N_PLAN; ++i) {{
    casadi_real s = 0.0;
    for (j = 0; j < {N}_PLAN_IN; ++j) s += {name}_plan_matrix[(size_t)i * {N}_PLAN_IN + j] * x[j];
    u_plan[i] = s;
  }}
}}

#endif /* {N}_STRUCTURE_H */
"""
    )
    return "\n".join(lines)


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
  static casadi_real P_data[{N}_P_NNZ + 1], q[{N}_N + 1], b[{N}_N_EQ + 1];
  static casadi_real l[{N}_N_IN + 1], u[{N}_N_IN + 1];
  static casadi_real x[{N}_PLAN_IN + 1], u_plan[{N}_N_PLAN + 1];
  long repeat = 0;
  int first = 1, k;
  if (argc > 2 && strcmp(argv[1], "-t") == 0) {{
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
  if ({name}_fill(p, P_data, q, b, l, u) != 0) {{
    fprintf(stderr, "{name}_fill failed\\n");
    return 1;
  }}
  printf("sizes %d %d %d %d %d\\n", {N}_N, {N}_N_EQ, {N}_N_IN, {N}_N_PARAMS, {N}_P_NNZ);
  print_int("P_colptr", {name}_P_colptr, {N}_N + 1);
  print_int("P_rowind", {name}_P_rowind, {N}_P_NNZ);
  print_real("P_data", P_data, {N}_P_NNZ);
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
  {name}_plan(x, u_plan);
  print_real("plan_of_ones", u_plan, {N}_N_PLAN);
  if (repeat > 0) {{
    long r;
    double acc = 0.0;
    clock_t t0 = clock();
    for (r = 0; r < repeat; ++r) {{
      p[0] += 1e-12;  /* keep the calls from being optimized away */
      {name}_fill(p, P_data, q, b, l, u);
      acc += q[0] + P_data[0];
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

## The QP

```
min_z  ½ zᵀ P z + qᵀ z   s.t.   A z = b,   l <= C z <= u
```

with n = {form.n} variables (`{N}_N`), {form.n_eq} equality rows (`{N}_N_EQ`) and
{form.n_in} inequality rows (`{N}_N_IN`). `P` (full symmetric, not only a triangle), `A`
and `C` are stored in compressed sparse columns (`<M>_colptr`, `<M>_rowind`, `<M>_data`,
0-based) in `{name}_structure.h`. `A` and `C` are constant; of `P`'s {form.P.nnz} nonzeros
the {form.P_var.size} at positions `{name}_P_var` of `P_data` depend on the parameters.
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
casadi_real p[{N}_N_PARAMS], P_data[{N}_P_NNZ], q[{N}_N], b[{N}_N_EQ + 1];
casadi_real l[{N}_N_IN], u[{N}_N_IN];
/* ... fill p ... */
{name}_fill(p, P_data, q, b, l, u);   /* 0 on success; NULL skips an output */
/* solve the QP with the CSC arrays {name}_P_colptr/_rowind + P_data, {name}_A_*, {name}_C_* */
{name}_plan(z_or_w, u_plan);          /* planned inputs u_plan[{N}_N_PLAN], time-major */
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


def export_c(
    ctrl: DeePC,
    directory: str | os.PathLike,
    name: str = "deepc_qp",
    solver: str | None = None,
) -> dict[str, Path]:
    """Write the QP data of ``ctrl`` as standalone C, with a README, ``main.c`` and Makefile.

    Parameters
    ----------
    ctrl : DeePC
        A built controller.
    directory : str or PathLike
        Target directory (created if missing; existing files of the same names are replaced).
    name : str
        Prefix of the files and C symbols; a valid C identifier.
    solver : None
        Only ``None`` (the QP data without a solver) is implemented.

    Returns
    -------
    dict of str to Path
        File name -> path of every written file.

    Raises
    ------
    ValueError
        ``name`` is not a valid C identifier.
    NotImplementedError
        ``solver`` is not None.
    OSError
        ``directory`` cannot be created or written.
    """
    name = _check_name(name)
    if solver is not None:
        raise NotImplementedError(
            f"export_c(solver={solver!r}): exporting a QP solver is not implemented yet; "
            "use solver=None (the QP data only)"
        )
    d = _check_directory(directory)
    form = ctrl.form
    fn = _renamed_data_fn(form.data_fn, f"{name}_data")

    work = Path(tempfile.mkdtemp(prefix=".export_", dir=d))
    generate_source(fn, work, f"{name}_data.c")
    written: dict[str, Path] = {}
    try:
        for fname in (f"{name}_data.c", f"{name}_data.h"):
            os.replace(work / fname, d / fname)
            written[fname] = d / fname
    finally:
        for f in work.iterdir():
            f.unlink()
        work.rmdir()

    texts = {
        f"{name}_structure.h": _structure_header(ctrl, name),
        "main.c": _main_c(name),
        "Makefile": _makefile(name),
    }
    for fname, text in texts.items():
        _write(d / fname, text)
        written[fname] = d / fname
    sizes = {f: p.stat().st_size for f, p in written.items()}
    _write(d / "README.md", _readme(ctrl, name, sizes))
    written["README.md"] = d / "README.md"
    return written
