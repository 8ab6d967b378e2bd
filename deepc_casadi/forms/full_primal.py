"""The primal form of the general problem on the whole combination ``g``.

The form of the problems the fast forms cannot carry: ``reg_g = "l1"`` with a general term
(``g = g⁺ - g⁻``, ``g⁺, g⁻ >= 0``, ``λ_g Σ(g⁺ + g⁻)``), and any ``reg_g`` with user terms
that read ``g`` itself (``g`` free; the row-space reduction would drop their null-space
part). Every term is written by :func:`deepc_casadi.general.write_primal`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..general import recover_primal, write_primal
from ..problem import ProblemSpec, QPData, row_space_basis, sym_params
from .base import QPForm

__all__ = ["FullPrimal"]


class FullPrimal(QPForm):
    """Primal QP in ``g`` itself (split into ``g⁺ - g⁻`` for ``reg_g = "l1"``).

    Parameters
    ----------
    spec : ProblemSpec
        The problem.
    """

    kind = "full_primal"
    label = "full primal"
    reg_g = ("l1", "l2", "projection")
    description = (
        "Full primal: the general DeePC problem in the combination g itself (g = g⁺ - g⁻ with "
        "g⁺, g⁻ >= 0 for the ℓ1 regularizer), every term a row or a cost of the QP."
    )

    @classmethod
    def supports(cls, spec: ProblemSpec) -> bool:
        """Every problem (the registry's last resort).

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        bool
        """
        return spec.reg_g in cls.reg_g

    def build(self, spec: ProblemSpec) -> QPData:
        """Write the problem in this form and extract its QP data.

        Parameters
        ----------
        spec : ProblemSpec
            The problem.

        Returns
        -------
        QPData
        """
        p, par = sym_params(spec)
        Nc = spec.Nc
        if spec.reg_g == "l1":
            G = np.hstack([np.eye(Nc), -np.eye(Nc)])
            c = ca.MX.sym("g_pm", 2 * Nc)
            reg = ca.sum1(c)
        else:
            G = np.eye(Nc)
            c = ca.MX.sym("g", Nc)
            if spec.reg_g == "l2":
                reg = ca.dot(c, c)
            else:
                B = row_space_basis(np.vstack([spec.Up, spec.Yp, spec.Uf]), spec.rank_rtol)
                reg = ca.bilin(ca.DM(np.eye(Nc) - B @ B.T), c, c)
        # the plans as variables: a sparse Hessian on 2·Nc variables instead of a dense one
        data, zs = write_primal(
            spec, p, par, c, G, par["lambda_g"] * reg, spec.reg_g == "l1", lift=True
        )
        self.z_slices = zs
        M = np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf])
        self.extra = {"G": G, "MG": M @ G}
        return data

    def recover(self, x, w, params, sl):
        """``(M g, g, σ)`` with ``g = G c``.

        Parameters
        ----------
        x, w : ndarray
            Primal solution and row multipliers.
        params : ndarray
            The parameter vector.
        sl : dict
            Its slices.

        Returns
        -------
        Mg, g, sigma : ndarray
        """
        return recover_primal(self, x, params, sl)

    def g_sensitivity(self, dx, dw):
        """``∂g = G ∂c``.

        Parameters
        ----------
        dx, dw : ndarray
            Derivatives of ``z`` and of the row multipliers.

        Returns
        -------
        ndarray
        """
        return self.extra["G"] @ dx[self.z_slices["core"]]

    def g_symbolic(self, x, lam_rows):
        """``g = G c``.

        Parameters
        ----------
        x, lam_rows : casadi.MX
            Conic solution and row multipliers.

        Returns
        -------
        casadi.MX
        """
        s = self.z_slices["core"]
        return ca.mtimes(ca.DM(self.extra["G"]), x[s.start : s.stop])

    def plan_matrix(self):
        """``u_plan = [Uf G, 0] z``.

        Returns
        -------
        M : ndarray
        reads : str
            ``"z"``.
        """
        M = np.zeros((self.spec.Uf.shape[0], self.n))
        M[:, self.z_slices["core"]] = self.spec.Uf @ self.extra["G"]
        return M, "z"

    def check_conic(self, solver: str, differentiable: bool, what: str) -> None:
        """Refuse ``daqp`` and ``osqp`` on the split ``g = g⁺ - g⁻`` (CasADi 3.8.2's plugins
        reported a failed solve on it in tests/test_terms.py, where qpoases solves it).

        Parameters
        ----------
        solver : str
            The plugin.
        differentiable : bool
            Whether derivatives are asked for.
        what : str
            The caller.

        Raises
        ------
        ValueError
        """
        if self.spec.reg_g == "l1" and solver in ("daqp", "osqp"):
            raise ValueError(
                f"{what}(solver={solver!r}) does not support this problem's full primal form "
                "(reg_g='l1' with general terms): the conic plugin failed on its singular "
                "Hessian in the tests. Use solver='qpoases' (or None to pick it)."
            )

    # -- the C export

    def check_export(self, solver: str) -> None:
        """Refuse every exported solver on the split ``g = g⁺ - g⁻`` (``reg_g = "l1"``):
        ``daqp`` and ``osqp`` fail on it (:meth:`check_conic`), ``qrqp`` on any ℓ1 term.

        Parameters
        ----------
        solver : str
            The conic plugin of the export.

        Raises
        ------
        ValueError
        """
        if self.spec.reg_g == "l1":
            terms = ", ".join(self.spec.general_terms())
            raise ValueError(
                f"export_c(solver={solver!r}) is refused for reg_g='l1' with these terms "
                f"({terms}): they need the full primal form (g = g⁺ - g⁻), on which the "
                "exported DAQP step failed on every window of the paper system (KKT residuals "
                "near 1) and CasADi's osqp plugin in the tests. Export its QP data "
                "(solver=None), or leave out what needs that form (lambda_proj, an "
                "extra_cost, user terms that read g)."
            )
