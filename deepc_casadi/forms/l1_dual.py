"""The Fenchel dual of the ℓ1-regularized problem (``reg_g = "l1"``)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..checks import dual_certificate_gap
from ..problem import ProblemSpec, QPData, psd_factor, qp_data, sym_params
from .base import QPForm

__all__ = ["L1Dual"]


def _dual_scaling(spec: ProblemSpec, z_slices: dict, sel: dict) -> np.ndarray:
    """Scale ``d`` of the dual's variables (``ν = d·z``), from the norms of their columns.

    A multiplier of the u_ini, y_ini or bound rows enters ``Mᵀν`` through one data row, so
    its size is the inverse of that row's, and the solvers' absolute tolerances then fail
    on data in other units (docs/performance.md, "Figures behind the code"). Variables
    whose column norm lies more than 8 times away from 1
    are scaled by the power of 2 nearest to its inverse (exact in floating point); the
    others, and the η factors of the tracking terms, which the weights make unit-free,
    keep ``d = 1``, so that data of ordinary scale give the same QP as without scaling.
    """
    d = np.ones(sum(sl.stop - sl.start for sl in z_slices.values()))
    uf, yf = np.linalg.norm(spec.Uf, axis=1), np.linalg.norm(spec.Yf, axis=1)
    norms = {
        "nu_up": np.linalg.norm(spec.Up, axis=1),
        "nu_yp": np.linalg.norm(spec.Yp, axis=1),
        "mu_u_hi": uf[sel["mu_u_hi"]],
        "mu_u_lo": uf[sel["mu_u_lo"]],
        "mu_y_hi": yf[sel["mu_y_hi"]],
        "mu_y_lo": yf[sel["mu_y_lo"]],
    }
    for nm, nr in norms.items():
        e = -np.log2(np.where(nr > 0.0, nr, 1.0))  # an all-zero row: nothing to scale
        d[z_slices[nm]] = np.where(np.abs(e) > 3.0, 2.0 ** np.round(e), 1.0)
    return d


class L1Dual(QPForm):
    """Fenchel dual of the ℓ1-regularized problem (``reg_g = "l1"``).

    Variables ``ν1`` (u_ini rows), ``ν2`` (y_ini rows), ``η_u``, ``η_y`` (factors of the
    tracking terms, ``ν3 = F_uᵀη_u + μ_u``, ``ν4 = F_yᵀη_y + μ_y``) and ``μ ≥ 0`` for every
    finite bound. ``J* = -min ψ*(ν)`` over ``|Mᵀν| <= λ_g`` (and ``|ν2| <= λ_y`` for an ℓ1
    slack); ``g`` is minus the multiplier of the ``|Mᵀν| <= λ_g`` rows. The QP variables
    are ``ν``, ``μ`` divided by a power-of-2 scale where their data rows are far from unit
    norm (:func:`_dual_scaling`); the row multipliers, and so ``g``, are not affected.

    Parameters
    ----------
    spec : ProblemSpec
        The problem (``reg_g = "l1"``).
    """

    kind = "l1_dual"
    label = "Fenchel dual"
    reg_g = ("l1",)
    description = (
        "ℓ1 dual: the Fenchel dual of the ℓ1-regularized problem; its Hessian and constraint "
        "matrices are constant and λ_g enters only the bounds -λ_g <= (Mᵀν)_i <= λ_g of the "
        "first Nc rows of C. The Hankel combination g is minus the multipliers of those rows."
    )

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
        Ti, N, m, pp = spec.T_ini, spec.N, spec.m, spec.p
        Qb = np.kron(np.eye(N), spec.Q)
        Rb = np.kron(np.eye(N), spec.R)
        Fu, Fy = psd_factor(Rb), psd_factor(Qb)
        u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
        p, par = sym_params(spec)

        blocks = [
            ("nu_up", m * Ti),
            ("nu_yp", pp * Ti),
            ("eta_u", Fu.shape[0]),
            ("eta_y", Fy.shape[0]),
        ]
        sel = {}
        for nm, b in (("mu_u_hi", u_hi), ("mu_u_lo", u_lo), ("mu_y_hi", y_hi), ("mu_y_lo", y_lo)):
            sel[nm] = np.flatnonzero(np.isfinite(b))
            blocks.append((nm, sel[nm].size))
        z_slices, k = {}, 0
        for nm, n in blocks:
            z_slices[nm] = slice(k, k + n)
            k += n
        n = k
        z = ca.MX.sym("z", n)
        d = _dual_scaling(spec, z_slices, sel)
        # unscaled blocks keep the plain symbol: ordinary data give the very same QP
        v = {nm: z[s] if np.all(d[s] == 1.0) else ca.DM(d[s]) * z[s] for nm, s in z_slices.items()}

        def embed(idx: np.ndarray, size: int) -> ca.DM:
            E = np.zeros((size, idx.size))
            E[idx, np.arange(idx.size)] = 1.0
            return ca.DM(E)

        nu3 = (
            ca.mtimes(ca.DM(Fu.T), v["eta_u"])
            + ca.mtimes(embed(sel["mu_u_hi"], m * N), v["mu_u_hi"])
            - ca.mtimes(embed(sel["mu_u_lo"], m * N), v["mu_u_lo"])
        )
        nu4 = (
            ca.mtimes(ca.DM(Fy.T), v["eta_y"])
            + ca.mtimes(embed(sel["mu_y_hi"], pp * N), v["mu_y_hi"])
            - ca.mtimes(embed(sel["mu_y_lo"], pp * N), v["mu_y_lo"])
        )
        # Not rescaled by λ_g on purpose: with z = ν/λ_g the tracking terms get weight λ_g and
        # noise-free (rank-deficient) data leave almost-unbounded directions for small λ_g
        # (proxsuite and daqp then report dual infeasibility); unscaled, λ_g stays in the bounds.
        lam_g = par["lambda_g"]
        lin = (
            ca.dot(v["nu_up"], par["u_ini"])
            + ca.dot(v["nu_yp"], par["y_ini"])
            + ca.dot(v["eta_u"], ca.mtimes(ca.DM(Fu), par["u_ref"]))
            + ca.dot(v["eta_y"], ca.mtimes(ca.DM(Fy), par["y_ref"]))
            + ca.dot(v["mu_u_hi"], ca.DM(u_hi[sel["mu_u_hi"]]))
            - ca.dot(v["mu_u_lo"], ca.DM(u_lo[sel["mu_u_lo"]]))
            + ca.dot(v["mu_y_hi"], ca.DM(y_hi[sel["mu_y_hi"]]))
            - ca.dot(v["mu_y_lo"], ca.DM(y_lo[sel["mu_y_lo"]]))
        )
        quad = 0.25 * ca.dot(v["eta_u"], v["eta_u"]) + 0.25 * ca.dot(v["eta_y"], v["eta_y"])
        if spec.reg_y == "l2":
            quad += ca.dot(v["nu_yp"], v["nu_yp"]) / (4.0 * par["lambda_y"])
        f = lin + quad
        Mt_nu = (
            ca.mtimes(ca.DM(spec.Up.T), v["nu_up"])
            + ca.mtimes(ca.DM(spec.Yp.T), v["nu_yp"])
            + ca.mtimes(ca.DM(spec.Uf.T), nu3)
            + ca.mtimes(ca.DM(spec.Yf.T), nu4)
        )
        Nc = spec.Nc
        rows = [Mt_nu]
        lo = [-lam_g * ca.DM.ones(Nc)]
        hi = [lam_g * ca.DM.ones(Nc)]
        if spec.reg_y == "l1":
            rows.append(v["nu_yp"])
            lo.append(-par["lambda_y"] * ca.DM.ones(pp * Ti))
            hi.append(par["lambda_y"] * ca.DM.ones(pp * Ti))
        n_mu = sum(sel[k].size for k in sel)
        if n_mu:
            mu = ca.vertcat(*[v[k] for k in ("mu_u_hi", "mu_u_lo", "mu_y_hi", "mu_y_lo")])
            rows.append(mu)
            lo.append(ca.DM.zeros(n_mu))
            hi.append(ca.DM.inf(n_mu))
        ineq = ca.vertcat(*rows)
        self.z_slices = z_slices
        self.extra = {"Fu": Fu, "Fy": Fy, "g_rows": slice(0, Nc), "z_scale": d}
        return qp_data(spec, z, p, f, ca.MX(0, 1), ineq, ca.vertcat(*lo), ca.vertcat(*hi))

    def recover(self, x, w, params, sl):
        """``(M g, g, σ)`` with ``g`` minus the multipliers of the ``|Mᵀν| <= λ_g`` rows.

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
        g = -w[self.extra["g_rows"]]
        Mg = self.M @ g
        k1 = self.spec.m * self.spec.T_ini
        sigma = Mg[k1 : k1 + self.spec.p * self.spec.T_ini] - params[sl["y_ini"]]
        return Mg, g, sigma

    def optimality_gap(self, checker, point) -> float:
        """The duality certificate (:func:`deepc_casadi.checks.dual_certificate_gap`).

        Parameters
        ----------
        checker : AnswerChecker
            The controller's checker.
        point : KKTPoint
            The answer.

        Returns
        -------
        float
        """
        return dual_certificate_gap(checker, point)

    def farkas_candidate(self, x):
        """``(ν_up, μ)`` of the ray ``x``: ``Mᵀν = 0`` with ``ν_yp = η = 0`` on a ray, which is
        ``Upᵀν_up + Gᵀμ = 0``, and ``ψ*`` decreasing along it is ``u_iniᵀν_up + hᵀμ < 0``.

        Parameters
        ----------
        x : ndarray
            The QP's last iterate along the ray.

        Returns
        -------
        tuple of ndarray
        """
        nu = self.extra["z_scale"] * x
        zs = self.z_slices
        mu = [nu[zs[k]] for k in ("mu_u_hi", "mu_u_lo", "mu_y_hi", "mu_y_lo")]
        return nu[zs["nu_up"]], np.concatenate(mu)

    def active_set_of(self, g, sigma, Mg, lo, hi):
        """Rows active at the dual point of ``(g, σ)`` (or of their signs): ``g_i > 0`` at
        ``-λ_g``, ``g_i < 0`` at ``+λ_g``; ``σ_i`` likewise at ``±λ_y`` (an ℓ1 slack);
        ``μ = 0`` for every bound the plan ``Mg`` does not reach.

        Parameters
        ----------
        g, sigma, Mg : ndarray
            The DeePC point and ``M g``.
        lo, hi : ndarray
            Row bounds.

        Returns
        -------
        tuple of ndarray
        """
        up, dn = np.zeros(lo.size, bool), np.zeros(lo.size, bool)
        rows = self.extra["g_rows"]
        cut = 1e-9 * max(np.abs(g).max(initial=0.0), 1e-300)
        up[rows], dn[rows] = g < -cut, g > cut
        k = rows.stop
        if self.spec.reg_y == "l1":
            ks = sigma.size
            cut = 1e-9 * max(np.abs(sigma).max(initial=0.0), 1e-300)
            up[k : k + ks], dn[k : k + ks] = sigma > cut, sigma < -cut
            k += ks
        s = self.spec
        plan = Mg[(s.m + s.p) * s.T_ini :]
        ulo, uhi, ylo, yhi = s.stacked_bounds()
        mm, slack = s.m * s.N, []
        # the μ blocks' order: u upper, u lower, y upper, y lower (finite bounds only)
        for bound, base, sign in ((uhi, 0, 1.0), (ulo, 0, -1.0), (yhi, mm, 1.0), (ylo, mm, -1.0)):
            idx = np.flatnonzero(np.isfinite(bound))
            slack.append(sign * (bound[idx] - plan[base + idx]) / (1.0 + np.abs(bound[idx])))
        slack = np.concatenate(slack)
        dn[k : k + slack.size] = slack > 1e-9
        return up, dn

    def g_sensitivity(self, dx, dw):
        """``∂g = -∂w`` of the ``g`` rows.

        Parameters
        ----------
        dx, dw : ndarray
            Derivatives of ``z`` and of the row multipliers.

        Returns
        -------
        ndarray
        """
        return -dw[self.extra["g_rows"]]

    def g_symbolic(self, x, lam_rows):
        """``g = -lam_rows`` of the ``g`` rows.

        Parameters
        ----------
        x, lam_rows : casadi.MX
            Conic solution and row multipliers.

        Returns
        -------
        casadi.MX
        """
        rows = self.extra["g_rows"]
        return -lam_rows[rows.start : rows.stop]

    def plan_matrix(self):
        """``u_plan = -Uf w[g_rows]``.

        Returns
        -------
        M : ndarray
            ``-Uf``.
        reads : str
            ``"w"``.
        """
        return -self.spec.Uf, "w"

    def screen_rows(self):
        """The ``|Mᵀν| <= λ_g`` rows, mostly inactive (the row screening's candidates).

        Returns
        -------
        ndarray of int
        """
        rows = self.extra["g_rows"]
        return np.arange(rows.start, rows.stop)

    def check_conic(self, solver: str, differentiable: bool, what: str) -> None:
        """Refuse ``daqp`` (segfaults on this QP in CasADi 3.8.2) and a differentiable
        ``osqp`` (its multipliers do not give the exact active set here).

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
        if solver == "daqp":
            raise ValueError(
                f"{what}(solver='daqp') does not support reg_g='l1' (solved through its "
                "Fenchel dual): CasADi 3.8.2's daqp plugin segfaults on that QP inside an MX "
                "Function with eps_prox > 0, which its singular Hessian needs, and is wrong "
                "without it. Use solver='qpoases' (exact, ~0.5-2 ms per call), or "
                "reg_g='l2'/'projection'."
            )
        if solver == "osqp" and differentiable:
            raise ValueError(
                f"{what}(solver='osqp') is not differentiable for reg_g='l1' (solved through "
                "its Fenchel dual): on that degenerate, LP-like QP OSQP's multipliers, polished "
                "or not, do not give CasADi the exact active set, and its derivatives were "
                "wrong while the plan was right. Use solver='qpoases' (exact derivatives, and "
                "milliseconds instead of seconds per call), or pass differentiable=False."
            )

    # -- the C export

    export_template = "l1_dual"

    def check_export(self, solver: str) -> None:
        """Refuse ``osqp``: far too slow at the export's accuracy on this LP-like dual.

        Parameters
        ----------
        solver : str
            The conic plugin of the export.

        Raises
        ------
        ValueError
        """
        if solver == "osqp":
            raise ValueError(
                "export_c(solver='osqp') is refused for reg_g='l1' (solved through its Fenchel "
                "dual): OSQP needed 12-18 s per solve on the paper system at the accuracy the "
                "export requires and hit its iteration limit on 2 of 3 windows. Use "
                "solver='daqp', or reg_g='l2'/'projection' with osqp."
            )

    def export_options(self, solver: str) -> dict | None:
        """DAQP's proximal iterations, which the ν blocks (no curvature) need.

        Parameters
        ----------
        solver : str
            The conic plugin of the export.

        Returns
        -------
        dict or None
        """
        if solver == "daqp":
            # the library's proximal weight: the fastest of 1e-3, 1e-5, 1e-6 on the paper
            # system and two zoo cases (docs/export.md); the C step's polish and certificate
            # refuse a loose answer, its other weights are the retries
            return {"daqp": {"eps_prox": 1e-6, "eta_prox": 1e-10, "iter_limit": 5000}}
        return None

    # -- new data (DeePC.update_data)

    def warm_map(self, old: QPForm):
        """The same multipliers ``ν = d·z`` under the new scale: ``z = (d_old/d_new) z_old``
        (None: other sizes).

        Parameters
        ----------
        old : QPForm
            The form on the previous data.

        Returns
        -------
        callable or None
        """
        if super().warm_map(old) is None or "z_scale" not in old.extra:
            return None
        ratio = old.extra["z_scale"] / self.extra["z_scale"]
        return lambda z: ratio * np.asarray(z, float)

    def _nu_map(self, spec: ProblemSpec) -> np.ndarray:
        """``T`` with ``ν = T (d·z)``, ``ν = [ν1; ν2; ν3; ν4]`` the multipliers of the rows
        of ``M = [Up; Yp; Uf; Yf]`` (data-free: the weights' factors and the bounds)."""
        zs, Ti, N, m, pp = self.z_slices, spec.T_ini, spec.N, spec.m, spec.p
        T = np.zeros(((m + pp) * (Ti + N), self.n))
        k3 = (m + pp) * Ti
        k4 = k3 + m * N
        T[: m * Ti, zs["nu_up"]] = np.eye(m * Ti)
        T[m * Ti : k3, zs["nu_yp"]] = np.eye(pp * Ti)
        T[k3:k4, zs["eta_u"]] = self.extra["Fu"].T
        T[k4:, zs["eta_y"]] = self.extra["Fy"].T
        u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
        for nm, b, base, sign in (
            ("mu_u_hi", u_hi, k3, 1.0),
            ("mu_u_lo", u_lo, k3, -1.0),
            ("mu_y_hi", y_hi, k4, 1.0),
            ("mu_y_lo", y_lo, k4, -1.0),
        ):
            idx = np.flatnonzero(np.isfinite(b))
            T[base + idx, np.arange(zs[nm].start, zs[nm].stop)] = sign
        return T

    def _pattern(self, spec: ProblemSpec) -> dict:
        """What :meth:`refresh` needs that the data do not change (the bounds' selections,
        the multipliers' map, the nonzeros' rows and columns), made once per structure and
        shared by the refreshed copies (their matrices keep this form's patterns)."""
        c = self.__dict__.get("_refresh_pattern")
        if c is not None:
            return c
        u_lo, u_hi, y_lo, y_hi = spec.stacked_bounds()
        pairs = (("mu_u_hi", u_hi), ("mu_u_lo", u_lo), ("mu_y_hi", y_hi), ("mu_y_lo", y_lo))
        C0, P0 = self.C, self.P
        rows, cols = C0.indices, np.repeat(np.arange(self.n), np.diff(C0.indptr))
        top = rows < spec.Nc
        c = {
            "sel": {nm: np.flatnonzero(np.isfinite(b)) for nm, b in pairs},
            "nu_map": self._nu_map(spec),
            "C_cols": cols,
            "top": top,
            "top_rows": rows[top],
            "top_cols": cols[top],
            "dense_top": bool(np.count_nonzero(top) == spec.Nc * self.n),
            "P_rows": P0.indices,
            "P_cols": np.repeat(np.arange(self.n), np.diff(P0.indptr)),
        }
        self.__dict__["_refresh_pattern"] = c
        return c

    def refresh(self, spec: ProblemSpec) -> QPForm:
        """This form on new data (:meth:`QPForm.refresh`): only the ``|Mᵀν| <= λ_g`` rows of
        ``C`` hold the data; a change of the power-of-2 scale ``d`` rescales ``P``, ``q`` and
        the other rows, and the generated data are rescaled accordingly
        (:attr:`~QPForm.scaled_data`).

        Parameters
        ----------
        spec : ProblemSpec
            The problem on the new data.

        Returns
        -------
        QPForm
        """
        from .base import fill_pattern

        c = self._pattern(spec)
        d = _dual_scaling(spec, self.z_slices, c["sel"])
        ratio = d / self.extra["z_scale"]
        M = np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf])
        C0 = self.C
        Ct = (M.T @ c["nu_map"]) * d
        if not c["dense_top"]:  # a sparse data block: its pattern must hold
            if fill_pattern(C0[: spec.Nc], Ct) is None:
                return super().refresh(spec)
        data = C0.data * ratio[c["C_cols"]]  # the other rows: ν_yp and μ, scaled
        data[c["top"]] = Ct[c["top_rows"], c["top_cols"]]
        C = sp.csc_matrix((data, C0.indices.copy(), C0.indptr.copy()), shape=C0.shape)
        # f_new(z) = f_old(ratio·z): P -> R P R, q -> R q
        Pc, rows, cols = self.P, c["P_rows"], c["P_cols"]
        P = Pc.copy()
        P.data = Pc.data * ratio[rows] * ratio[cols]
        s = np.ones(max(k.stop for k in self.out_slices.values()))
        var = self.P_var
        s[self.out_slices["P"]] = ratio[rows[var]] * ratio[cols[var]]
        s[self.out_slices["q"]] = ratio
        base, s0 = self.scaled_data or (self.eval_fn, np.ones_like(s))
        s = s0 * s
        rescaled = bool(np.any(s != 1.0))
        fn = None if rescaled else base
        new = self._with_numbers(spec, P, self.A, C, fn, M=M, z_scale=d)
        new.scaled_data = (base, s) if rescaled else None
        return new
