"""The active set of a tiny window from its linear-programming limit (``reg_g = "l1"``).

A window ``α·w`` with ``α`` far below the data's scale (a plant at rest on its reference,
``y_ini ~ 1e-12 … 1e-5``) costs ``α²·tracking + α·(λ_g‖g‖₁ + λ_y‖σ‖₁)``: the ℓ1 terms
dominate and the solvers' absolute tolerances (1e-9) are of the window's own size, so the
ℓ1 dual is answered by a ν at which no ``|Mᵀν| <= λ_g`` row is active (``g = 0``, all of
``y_ini`` put into ``σ``, 10²–10⁴ times the optimum). The limit problem
``min λ_g‖g‖₁ + λ_y‖σ‖₁, Up g = u_ini, Yp g - σ = y_ini`` is positively homogeneous, so it is
solved at unit scale (the window divided by ``α``, HiGHS through highspy); its support is a
guess of the QP's active set, which the active-set polish turns into the exact KKT point of
the full QP (tracking, bounds and all) and the checks certify or refuse like any other answer.
"""

from __future__ import annotations

import highspy
import numpy as np
import scipy.sparse as sp

__all__ = ["TINY_WINDOW", "L1Limit", "window_scale", "l1_limit"]

#: largest window entry, relative to its channel's data scale, that counts as tiny
TINY_WINDOW = 1e-5


def window_scale(params: np.ndarray, sl: dict, u_sc: np.ndarray, y_sc: np.ndarray) -> float:
    """``max |entry| / channel scale`` over the past window ``u_ini``, ``y_ini``.

    Parameters
    ----------
    params : ndarray
        The step's parameter vector; ``sl`` its slices.
    sl : dict
        ``ProblemSpec.param_slices()``.
    u_sc, y_sc : ndarray
        Per-channel data scales (``max|data|`` of each input and output).

    Returns
    -------
    float
    """
    m, p = u_sc.size, y_sc.size
    parts = (("u_ini", u_sc, m), ("y_ini", y_sc, p))
    return max(
        float(np.abs(params[sl[k]].reshape(-1, n) / sc).max(initial=0.0)) for k, sc, n in parts
    )


def l1_limit(spec, params: np.ndarray, sl: dict):
    """The ℓ1 limit of a window (module docstring), or None when it is unbounded or HiGHS
    fails; a one-off :class:`L1Limit` (no model kept between calls).

    The limit keeps the tracking cost's gradient at ``g = 0`` (``-2 Yfᵀ Q y_ref - 2 Ufᵀ R
    u_ref``, linear, so the limit stays homogeneous in the window): a small past window with
    a reference far away (a plant at rest told to move) has a small ``g`` too. The sides
    returned mark the support of ``g`` and ``σ`` and also the entries at zero whose reduced
    cost is 0: the limit is degenerate (fewer nonzeros than equality rows), its dual is then
    not fixed by the support alone, and those tight rows pin it in the active-set solve.

    Parameters
    ----------
    spec : ProblemSpec
        The problem (``reg_g = "l1"``); with ``reg_y = "l2"`` the slack is free in the limit.
    params : ndarray
        The step's parameter vector (window, references, weights); ``sl`` its slices.
    sl : dict
        ``ProblemSpec.param_slices()``.

    Returns
    -------
    g : ndarray
        The limit's ``g`` (at the window's scale).
    g_side, sigma_side : ndarray
        ``±1`` on the entries taken as active with that sign (``-1``: ``g_i < 0``), 0 else.
    None
        When the limit is unbounded or HiGHS does not solve it, or the past window is zero
        and a cost of the LP negative (a zero window with no such cost has ``g = 0``).

    Examples
    --------
    >>> import numpy as np
    >>> from deepc_casadi import DeePC
    >>> from deepc_casadi.tiny import l1_limit
    >>> from plants import zoo
    >>> case = zoo.build("tiny-windows")
    >>> ctrl = DeePC(**case.deepc_kwargs("l1"))
    >>> sl = ctrl.spec.param_slices()
    >>> p = np.zeros(ctrl.spec.n_params)
    >>> u_ini, y_ini, y_ref = case.windows[0]
    >>> p[sl["u_ini"]], p[sl["y_ini"]] = u_ini.ravel(), y_ini.ravel()
    >>> p[sl["lambda_g"]], p[sl["lambda_y"]] = ctrl.lambda_g, ctrl.lambda_y
    >>> g, g_side, sigma_side = l1_limit(ctrl.spec, p, sl)
    >>> bool(np.all(g_side[g > 0] == 1.0))
    True
    """
    return L1Limit()(spec, params, sl)


class L1Limit:
    """The ℓ1 limit LP of one problem in one HiGHS model kept between calls.

    The LP's matrix is the data's (``Up``, ``Yp``); a call changes its costs (references,
    weights) and right-hand side (the window) and re-solves from the previous basis: in a
    closed loop that answers the limit in ~1/5 of a new model's time (docs/performance.md).
    A new data set (another ``Up`` or ``Yp``) builds a new model. :meth:`reset` drops the
    model, so that a run does not depend on the bases of earlier ones (a degenerate LP's
    vertex may).
    """

    def __init__(self) -> None:
        self._highs = None
        self._data: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """Drop the model and its basis."""
        self._highs = self._data = None

    def _model(self, Up: np.ndarray, Yp: np.ndarray, c: np.ndarray, rhs: np.ndarray):
        """The kept model when it is of this data (its costs and right-hand side set), a new
        one otherwise."""
        h, data = self._highs, self._data
        if h is not None and np.array_equal(data[0], Up) and np.array_equal(data[1], Yp):
            n_col, n_row = c.size, rhs.size
            h.changeColsCost(n_col, np.arange(n_col, dtype=np.int32), c)
            h.changeRowsBounds(n_row, np.arange(n_row, dtype=np.int32), rhs, rhs)
            return h
        ku, ks = Up.shape[0], Yp.shape[0]
        I, Z = np.eye(ks), np.zeros((ku, 2 * ks))
        A = sp.csc_matrix(np.block([[Up, -Up, Z], [Yp, -Yp, -I, I]]))
        n_col = c.size
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        # the re-solves start from the last basis; presolve would only rebuild it
        h.setOptionValue("presolve", "off")
        # the arrays' overload: filling a HighsLp's fields cost more than the solve
        h.passModel(
            n_col,
            rhs.size,
            A.nnz,
            int(highspy.MatrixFormat.kColwise),
            int(highspy.ObjSense.kMinimize),
            0.0,
            c,
            np.zeros(n_col),
            np.full(n_col, highspy.kHighsInf),
            rhs,
            rhs,
            A.indptr.astype(np.int32),
            A.indices.astype(np.int32),
            A.data,
            np.zeros(n_col, dtype=np.int32),  # every column continuous
        )
        self._highs, self._data = h, (Up.copy(), Yp.copy())
        return h

    def __call__(self, spec, params: np.ndarray, sl: dict):
        """The limit of this window: as :func:`l1_limit`.

        Parameters
        ----------
        spec : ProblemSpec
            The problem (``reg_g = "l1"``).
        params : ndarray
            The step's parameter vector; ``sl`` its slices.
        sl : dict
            ``ProblemSpec.param_slices()``.

        Returns
        -------
        tuple of ndarray or None
            ``(g, g_side, sigma_side)`` as :func:`l1_limit`.
        """
        lam_g, lam_y = float(params[sl["lambda_g"]][0]), float(params[sl["lambda_y"]][0])
        Nc, ks = spec.Up.shape[1], spec.Yp.shape[0]
        rhs = np.concatenate([params[sl["u_ini"]], params[sl["y_ini"]]])
        alpha = float(np.abs(rhs).max(initial=0.0))
        # the tracking gradient at g = 0, one (N, p) / (N, m) block product per weight
        N = spec.N
        q_y = (params[sl["y_ref"]].reshape(N, -1) @ spec.Q.T).reshape(-1)
        q_u = (params[sl["u_ref"]].reshape(N, -1) @ spec.R.T).reshape(-1)
        d = -2.0 * (spec.Yf.T @ q_y + spec.Uf.T @ q_u)
        w_s = lam_y if spec.reg_y == "l1" else 0.0
        c = np.concatenate([lam_g + d, lam_g - d, np.full(2 * ks, w_s)])
        if not alpha > 0.0:
            # a zero past window: the LP's right-hand side is 0, so x = 0 is optimal when no
            # cost is negative (reduced costs c, dual 0); otherwise it may be unbounded
            if np.any(c < 0.0):
                return None
            x, rc = np.zeros(c.size), c
        else:
            h = self._model(spec.Up, spec.Yp, c, rhs / alpha)
            h.run()
            if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
                # unbounded: the reference pulls harder than λ_g, curvature matters; a model
                # in an unknown state is not kept
                if h.getModelStatus() != highspy.HighsModelStatus.kUnbounded:
                    self.reset()
                return None
            sol = h.getSolution()
            x, rc = np.asarray(sol.col_value) * alpha, np.asarray(sol.col_dual)
        # reduced costs: tight where 0
        tight = (x > 1e-9 * max(x.max(initial=0.0), 1e-300)) | (rc <= 1e-7 * (np.abs(c) + lam_g))
        side = tight[:Nc].astype(float) - tight[Nc : 2 * Nc]
        sigma_side = tight[2 * Nc : 2 * Nc + ks].astype(float) - tight[2 * Nc + ks :]
        if spec.reg_y != "l1":
            sigma_side[:] = 0.0
        return x[:Nc] - x[Nc : 2 * Nc], side, sigma_side
