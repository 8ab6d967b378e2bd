"""A certificate that a DeePC window has no feasible plan (a Farkas certificate).

The constraints of every form are those of the DeePC problem: ``Up g = u_ini``,
``Yp g = y_ini + σ_y`` with ``σ_y`` free (it is a penalised slack) and the plan bounds
``lo <= [Uf; Yf] g <= hi``. The slack makes the ``Yp`` rows always satisfiable, so the window
is infeasible exactly when ``{Up g = u_ini, G g <= h}`` (``G``, ``h``: the finite bounds
written as ``<=`` rows) has no solution. By Farkas' lemma that holds when some ``y`` and
``z >= 0`` have ``Upᵀy + Gᵀz = 0`` and ``u_iniᵀy + hᵀz < 0``.

:class:`FarkasCertifier` checks a candidate ``(y, z)`` with a bound that holds in floating
point: for every feasible ``g``, ``rᵀg = yᵀUp g + zᵀG g <= u_iniᵀy + hᵀz = -δ`` with
``r = Upᵀy + Gᵀz``, so ``‖g‖₁ >= δ / ‖r‖∞``. A candidate is accepted when that radius is
beyond ``1/tol`` times the size of a ``g`` that reproduces the data's scale (a plan that far
out is no answer of a well-posed problem at ``check_tol``); the status then states the radius.
Candidates come from the solver (the ray of an unbounded ℓ1 dual) or from a least-squares
phase 1 (:meth:`FarkasCertifier.phase1`, non-negative least squares on the certificate's own
conditions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FarkasCertifier", "Infeasibility"]


@dataclass(frozen=True)
class Infeasibility:
    """A verified Farkas certificate of one window.

    Attributes
    ----------
    radius : float
        Every ``g`` meeting the window's constraints has ``‖g‖₁ >= radius``.
    margin : float
        ``δ = -(u_iniᵀy + hᵀz)`` of the row-scaled certificate (``max|y|, max z = 1``).
    residual : float
        ``‖Upᵀy + Gᵀz‖∞`` of the row-scaled certificate.
    rows : str
        The constraints the certificate combines (``"u_ini"``, ``"u bounds"``, ``"y bounds"``).
    source : str
        Where the candidate came from (``"solver's ray"`` or ``"phase-1 least squares"``).
    """

    radius: float
    margin: float
    residual: float
    rows: str
    source: str

    def status(self) -> str:
        """The ``DeePCSolution.status`` text.

        Returns
        -------
        str
            ``"infeasible: ..."`` with the rows combined and the radius.
        """
        return (
            f"infeasible: no plan meets the past window and the bounds (Farkas certificate "
            f"from the {self.source} on the {self.rows} rows: every g meeting them has "
            f"‖g‖₁ >= {self.radius:.1e})"
        )


class FarkasCertifier:
    """The window-independent data of the feasibility system ``Up g = u_ini, G g <= h``.

    Rows are scaled to unit infinity norm (a row of zeros keeps scale 1), so that the
    certificate's entries weigh the constraints in comparable units.

    Only the hard constraints of the problem enter (a certificate on some of the rows proves
    the whole problem infeasible): no output bounds with ``y_bounds="soft"`` and no
    ``u_ini`` rows with a ``u_ini`` slack (``lambda_u``), whose rows are penalties.

    Parameters
    ----------
    spec : ProblemSpec
        The problem (Hankel blocks and bounds).
    bounds : tuple of ndarray, optional
        ``(u_lo, u_hi, y_lo, y_hi)`` over the horizon (this call's per-call bounds); None:
        the constructor's (:meth:`~deepc_casadi.problem.ProblemSpec.stacked_bounds`).
    """

    def __init__(self, spec, bounds=None) -> None:
        ulo, uhi, ylo, yhi = spec.stacked_bounds() if bounds is None else bounds
        if spec.y_bounds == "soft":
            ylo, yhi = np.full_like(ylo, -np.inf), np.full_like(yhi, np.inf)
        blocks, rhs, kinds = [], [], []
        for rows, lo, hi, what in ((spec.Uf, ulo, uhi, "u"), (spec.Yf, ylo, yhi, "y")):
            for bound, sign in ((hi, 1.0), (lo, -1.0)):
                k = np.flatnonzero(np.isfinite(bound))
                blocks.append(sign * rows[k])
                rhs.append(sign * bound[k])
                kinds.append(np.full(k.size, what))
        Nc = spec.Up.shape[1]
        G = np.vstack(blocks) if blocks else np.zeros((0, Nc))
        h = np.concatenate(rhs) if rhs else np.zeros(0)
        self.kinds = np.concatenate(kinds) if kinds else np.zeros(0, dtype=str)
        Up = spec.Up if spec.lambda_u is None else spec.Up[:0]
        self._n_e = Up.shape[0]  # the u_ini entries the certificate reads
        self.e_scale = _row_scale(Up)
        self.G_scale = _row_scale(G)
        self.Ue = Up / self.e_scale[:, None]
        self.G = G / self.G_scale[:, None]
        self.h = h / self.G_scale
        self.has_bounds = self.G.shape[0] > 0
        # the ‖g‖₁ of a combination of columns that reproduces the data's scale
        col = np.max([np.abs(B).max(axis=0) for B in (spec.Up, spec.Yp, spec.Uf, spec.Yf)], axis=0)
        self.g_unit = 1.0 / max(float(col.max(initial=0.0)), 1e-300)
        self._B = self._GK = None  # the phase 1's matrices, made on first use

    def check(self, y, z, u_ini, tol: float, source: str) -> Infeasibility | None:
        """Verify a candidate ``(y, z)`` for the unscaled rows; None when it proves nothing.

        ``y`` is refitted by least squares to the given ``z`` (which only lowers the
        residual); ``z`` is clipped to ``>= 0``.

        Parameters
        ----------
        y : ndarray (m·T_ini,) or None
            Multipliers of the ``Up g = u_ini`` rows (None: fitted).
        z : ndarray
            Multipliers of the bound rows (the order of :attr:`G`, ``>= 0``).
        u_ini : ndarray (m·T_ini,)
            The window's past inputs.
        tol : float
            ``check_tol``.
        source : str
            Named in the status.

        Returns
        -------
        Infeasibility or None
        """
        if not self.has_bounds:
            return None  # Up g = u_ini alone: the solvers' least-squares answer is the check
        z = np.maximum(np.asarray(z, dtype=float) * self.G_scale, 0.0)
        if not np.isfinite(z).all() or not z.any():
            return None
        e = np.asarray(u_ini, dtype=float)[: self._n_e] / self.e_scale
        Gz = self.G.T @ z
        if self.Ue.shape[0]:
            # the best y for this z: the residual's least-squares minimum
            y = np.linalg.lstsq(self.Ue.T, -Gz, rcond=None)[0]
        else:
            y = np.zeros(0)
        s = max(np.abs(y).max(initial=0.0), z.max())
        y, z = y / s, z / s
        r = self.Ue.T @ y + self.G.T @ z
        margin = -float(e @ y + self.h @ z)
        res = float(np.abs(r).max(initial=0.0))
        if not margin > 0.0:
            return None
        radius = margin / res if res > 0.0 else np.inf
        if radius < self.g_unit / tol:
            return None
        used = ["u_ini"] if np.abs(y).max(initial=0.0) > 1e-12 else []
        for what, label in (("u", "u bounds"), ("y", "y bounds")):
            if np.any(z[self.kinds == what] > 1e-12):
                used.append(label)
        return Infeasibility(radius, margin, res, ", ".join(used), source)

    def phase1(self, u_ini, tol: float) -> Infeasibility | None:
        """Search a certificate: the non-negative least-squares phase 1 of the constraints.

        With ``y`` eliminated (``y = -K Gᵀz``, ``K`` the pseudo-inverse of ``Upᵀ``, rows
        scaled), a certificate is a ``z >= 0`` with ``(I - UpᵀK) Gᵀz = 0`` and
        ``cᵀz = -1``, ``c = h - G Kᵀu_ini``: the NNLS problem
        ``min ‖[(I - UpᵀK) Gᵀ; cᵀ] z - [0; -1]‖`` has residual 0 exactly when the window is
        infeasible (Lawson-Hanson's active-set method, finite); its ``z`` is then verified
        by :meth:`check` like any candidate.

        Parameters
        ----------
        u_ini : ndarray (m·T_ini,)
            The window's past inputs.
        tol : float
            ``check_tol``.

        Returns
        -------
        Infeasibility or None
            None when the least-squares minimum is not 0 (a feasible window) or its ``z``
            does not verify.
        """
        if not self.has_bounds:
            return None
        from scipy.optimize import nnls  # only on a failed step

        if self._B is None:
            K = np.linalg.pinv(self.Ue.T)  # (m·T_ini, Nc)
            self._GK = self.G @ K.T
            self._B = self.G.T - self.Ue.T @ (K @ self.G.T)
        e = np.asarray(u_ini, dtype=float)[: self._n_e] / self.e_scale
        c = self.h - self._GK @ e
        M = np.vstack([self._B, c[None, :]])
        rhs = np.zeros(M.shape[0])
        rhs[-1] = -1.0
        try:
            z, _ = nnls(M, rhs, maxiter=10 * M.shape[1])
        except RuntimeError:  # its iteration limit: no certificate
            return None
        return self.check(None, z / self.G_scale, u_ini, tol, "phase-1 least squares")


def _row_scale(M: np.ndarray) -> np.ndarray:
    s = np.abs(M).max(axis=1, initial=0.0) if M.size else np.ones(M.shape[0])
    return np.where(s > 0.0, s, 1.0)
