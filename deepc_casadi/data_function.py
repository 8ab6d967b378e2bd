"""The controller as a ``casadi.Function`` whose data are inputs (``to_function(data="inputs")``).

The embedded user's adaptive case: the Function takes the data ``u_data (T, m)``,
``y_data (T, p)`` besides the windows and solves the DeePC problem on them, so one Function
(or the C that CasADi generates from it) serves every new data set. The Hankel blocks are
built symbolically from the data inputs and the QP is written in the combination ``g``
itself, the plans lifted as variables (the reduced and the dual forms need an SVD or a
scaling of the data, which CasADi cannot carry symbolically):

``min λ_g‖g‖² + ‖y − y_ref‖²_Q + ‖u − u_ref‖²_R + λ_y r(σ)`` subject to ``Up g = u_ini``,
``Yp g − σ = y_ini``, ``Uf g = u``, ``Yf g = y`` and the input and output bounds on ``u``,
``y`` (``r`` the ℓ2 or ℓ1 slack penalty, ``σ = s⁺ − s⁻``, ``s± >= 0`` for ℓ1). With
``λ_g > 0`` its plans are those of :meth:`DeePC.solve` on the same data (the null-space
part of ``g`` only adds to the regularizer). Supported: ``reg_g = "l2"`` on the basic
problem (no general terms), raw data (no ``hankel_rank``); the rest is refused with the
reason. The persistency of excitation of the data inputs is not checked inside the
Function (:meth:`DeePC.update_data` checks it).

With ``solver="qrqp"`` CasADi generates the whole Function as C without a solver library
(``fn.generate("deepc_data.c")``): a controller whose data an embedded target replaces
itself (tests/test_to_function_data.py compiles and calls it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .controller import DeePC

__all__ = ["data_function", "check_data_inputs"]


def check_data_inputs(ctrl: DeePC) -> None:
    """Refuse the controllers whose data cannot be Function inputs (``data="inputs"``).

    Parameters
    ----------
    ctrl : DeePC
        A built controller.

    Raises
    ------
    ValueError
        For ``reg_g`` other than ``"l2"``, general terms, or the low-rank data step; the
        message names ``data`` and says why.
    """
    spec = ctrl.spec
    why = None
    if spec.reg_g != "l2":
        why = (
            f"reg_g={spec.reg_g!r} is solved through a form built numerically from the data "
            "(the ℓ1 dual's power-of-2 scaling, the projection's row-space SVD), which CasADi "
            "cannot build from symbolic data; only reg_g='l2' is offered"
        )
    elif not spec.is_basic():
        why = f"the general terms ({', '.join(spec.general_terms())}) are not offered"
    elif ctrl.low_rank is not None:
        why = "the low-rank data step (hankel_rank) is an SVD of the data, not symbolic"
    if why is not None:
        raise ValueError(
            f"to_function(data='inputs'): {why}; use data='frozen' (the current data as "
            "constants; make the Function again after update_data)"
        )


def _sym_hankel(w: ca.MX, depth: int, cols: int) -> ca.MX:
    """The depth-``depth`` block Hankel matrix of the ``(T, c)`` symbol ``w`` (time-major
    block rows, as :func:`deepc_casadi.hankel.hankel`)."""
    return ca.vertcat(*[w[i : i + cols, :].T for i in range(depth)])


def data_function(ctrl: DeePC, ins: list, par_blocks: dict, solver: str, opts: dict, name: str):
    """The Function of ``to_function(data="inputs")`` (called by it, options checked).

    Parameters
    ----------
    ctrl : DeePC
        A built controller (:func:`check_data_inputs` passed).
    ins : list of (str, casadi.MX)
        The window inputs of ``to_function`` (``u_ini``, ``y_ini``, ``y_ref``,
        ``lambda_g``, ...), in order.
    par_blocks : dict
        Their stacked values: ``u_ini``, ``y_ini``, ``y_ref``, ``u_ref`` (time-major
        vectors), ``lambda_g``, ``lambda_y``.
    solver : str
        The conic plugin.
    opts : dict
        Its options.
    name : str
        The Function's name.

    Returns
    -------
    casadi.Function
        ``name(*ins, u_data, y_data) -> (u_plan, y_plan)``.
    """
    spec = ctrl.spec
    m, p, Ti, N = spec.m, spec.p, spec.T_ini, spec.N
    T, L = ctrl.u_data.shape[0], Ti + N
    Nc = T - L + 1
    u_data, y_data = ca.MX.sym("u_data", T, m), ca.MX.sym("y_data", T, p)
    Hu, Hy = _sym_hankel(u_data, L, Nc), _sym_hankel(y_data, L, Nc)
    Up, Uf, Yp, Yf = Hu[: m * Ti, :], Hu[m * Ti :, :], Hy[: p * Ti, :], Hy[p * Ti :, :]
    l1 = spec.reg_y == "l1"
    ns, nu, ny = p * Ti, m * N, p * N
    n_s = 2 * ns if l1 else ns
    # z = [g; slack; u; y]
    lam_g, lam_y = par_blocks["lambda_g"], par_blocks["lambda_y"]
    Qb, Rb = np.kron(np.eye(N), spec.Q), np.kron(np.eye(N), spec.R)
    slack_h = ca.MX(n_s, n_s) if l1 else 2 * lam_y * ca.MX.eye(ns)
    H = ca.diagcat(2 * lam_g * ca.MX.eye(Nc), slack_h, ca.MX(ca.DM(2 * Rb)), ca.MX(ca.DM(2 * Qb)))
    slack_q = lam_y * ca.MX.ones(n_s) if l1 else ca.MX(ns, 1)
    q = ca.vertcat(
        ca.MX(Nc, 1),
        slack_q,
        -2 * ca.mtimes(ca.DM(Rb), par_blocks["u_ref"]),
        -2 * ca.mtimes(ca.DM(Qb), par_blocks["y_ref"]),
    )
    S = ca.horzcat(-ca.DM.eye(ns), ca.DM.eye(ns)) if l1 else -ca.DM.eye(ns)
    K = ca.vertcat(
        ca.horzcat(Up, ca.MX(m * Ti, n_s + nu + ny)),
        ca.horzcat(Yp, ca.MX(S), ca.MX(ns, nu + ny)),
        ca.horzcat(Uf, ca.MX(nu, n_s), -ca.MX.eye(nu), ca.MX(nu, ny)),
        ca.horzcat(Yf, ca.MX(ny, n_s + nu), -ca.MX.eye(ny)),
    )
    rhs = ca.vertcat(par_blocks["u_ini"], par_blocks["y_ini"], ca.MX(nu + ny, 1))
    u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
    s_lo = np.zeros(n_s) if l1 else np.full(ns, -np.inf)
    lbx = np.concatenate([np.full(Nc, -np.inf), s_lo, u_lo, y_lo])
    ubx = np.concatenate([np.full(Nc, np.inf), np.full(n_s, np.inf), u_hi, y_hi])
    qp = ca.conic(f"{name}_qp", solver, {"h": H.sparsity(), "a": K.sparsity()}, opts)
    sol = qp(h=H, g=q, a=K, lba=rhs, uba=rhs, lbx=ca.DM(lbx), ubx=ca.DM(ubx))
    x = sol["x"]
    u_plan = ca.reshape(x[Nc + n_s : Nc + n_s + nu], m, N).T
    y_plan = ca.reshape(x[Nc + n_s + nu :], p, N).T
    names = [nm for nm, _ in ins] + ["u_data", "y_data"]
    syms = [v for _, v in ins] + [u_data, y_data]
    return ca.Function(name, syms, [u_plan, y_plan], names, ["u_plan", "y_plan"])
