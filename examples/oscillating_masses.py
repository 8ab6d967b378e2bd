"""do-mpc's ``oscillating_masses_discrete`` example, with DeePC beside a model-based MPC.

The problem is do-mpc's (examples/oscillating_masses_discrete: template_model.py,
template_mpc.py, main.py): four states (two masses, position and velocity), one input,
``x_{t+1} = A x_t + B u_t``; horizon 7 with the cost ``Σ_{k=0}^{7} ‖x_k‖²`` (its ``lterm``
and ``mterm``) and ``set_rterm(u=1e-4)``, i.e. ``1e-4 Σ_k (u_k − u_{k−1})²`` with ``u_{−1}``
the last applied input (0 at the start); ``|x| ≤ [4, 10, 4, 10]``, ``|u| ≤ 0.5``; the state
starts at ``np.random.seed(99); x0 = np.random.uniform(-3, 3, (4, 1))`` and the loop runs
50 steps.

DeePC sees the state as its output (``y = x``) and knows nothing of ``A``, ``B``: it is built
on 200 samples of the plant under a uniform input in ``[-0.5, 0.5]``. Its plan
``y_0 .. y_{N-1}`` is ``x_t .. x_{t+N-1}``, so horizon ``N = 7 + 1`` holds do-mpc's states
``x_0 .. x_7`` (the last plan input only moves the state after the horizon: with no weight on
``u`` it repeats the one before, at no rate cost). ``R_delta = 1e-4`` is do-mpc's rterm, with
``u_{−1}`` the last row of ``u_ini``; the past window is hard (``lambda_y=None``) and
``T_ini = 1`` (the state is measured). The model-based MPC is the same QP written in CasADi
from ``A``, ``B`` and solved with CasADi's active-set ``qrqp``.

Run from the repository root: ``python examples/oscillating_masses.py [--steps 50]
[--noise 0.0]`` (``--noise``: output-noise standard deviation on DeePC's data).
"""

import argparse

import casadi as ca
import numpy as np

from deepc_casadi import DeePC
from plants import GaussianNoise, collect_data, from_matrices

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=50)
parser.add_argument("--noise", type=float, default=0.0)
args = parser.parse_args()

# do-mpc's template_model.py: the discrete oscillating masses
A = np.array(
    [
        [0.763, 0.460, 0.115, 0.020],
        [-0.899, 0.763, 0.420, 0.115],
        [0.115, 0.020, 0.763, 0.460],
        [0.420, 0.115, -0.899, 0.763],
    ]
)
B = np.array([[0.014], [0.063], [0.221], [0.367]])
X_MAX = np.array([4.0, 10.0, 4.0, 10.0])
U_MAX, RTERM, HORIZON = 0.5, 1e-4, 7

# do-mpc's main.py: the initial state
# (np.random.seed(99) then np.random.uniform: the legacy generator's stream, seeded alike)
x0 = np.random.RandomState(99).uniform(-3 * np.ones((4, 1)), 3 * np.ones((4, 1))).ravel()


def model_mpc() -> ca.Function:
    """do-mpc's QP from the model: ``(x0, u_prev) -> u_0..u_6`` (CasADi, qrqp)."""
    x_init, u_prev = ca.SX.sym("x0", 4), ca.SX.sym("u_prev")
    u = ca.SX.sym("u", HORIZON)
    x, cost, rows = x_init, ca.sumsqr(x_init), []
    for k in range(HORIZON):
        cost += RTERM * (u[k] - (u_prev if k == 0 else u[k - 1])) ** 2
        x = ca.mtimes(ca.DM(A), x) + ca.DM(B) * u[k]
        cost += ca.sumsqr(x)  # the lterm of x_1..x_6 and the mterm of x_7
        rows.append(x)
    qp = {"x": u, "p": ca.vertcat(x_init, u_prev), "f": cost, "g": ca.vertcat(*rows)}
    opts = {"print_iter": False, "print_header": False, "print_info": False}
    S = ca.qpsol("mpc", "qrqp", qp, opts)
    lbg, ubg = np.tile(-X_MAX, HORIZON), np.tile(X_MAX, HORIZON)
    p = ca.SX.sym("p", 5)
    sol = S(p=p, lbx=-U_MAX, ubx=U_MAX, lbg=lbg, ubg=ubg)
    return ca.Function("mpc_plan", [p], [sol["x"]])


def closed_loop(policy) -> tuple[np.ndarray, np.ndarray]:
    """do-mpc's loop: ``x_{t+1} = A x_t + B u_t`` from x0, ``u_t = policy(t, x, u)``."""
    x = np.zeros((args.steps + 1, 4))
    u = np.zeros(args.steps)
    x[0] = x0
    for t in range(args.steps):
        u[t] = policy(t, x, u)
        x[t + 1] = A @ x[t] + B[:, 0] * u[t]
    return x, u


mpc = model_mpc()
x_mpc, u_mpc = closed_loop(
    lambda t, x, u: float(mpc(np.r_[x[t], u[t - 1] if t else 0.0])[0]),
)

# DeePC on data of the plant, y = x
plant = from_matrices(A, B, np.eye(4), np.zeros((4, 1)), dt=0.5, name="oscillating_masses")
noise = GaussianNoise(args.noise**2) if args.noise > 0 else None
u_data, y_data = collect_data(
    plant, T=200, excitation="uniform", variance=U_MAX**2 / 3, noise=noise, seed=0
)
ctrl = DeePC(
    u_data,
    y_data,
    T_ini=1,
    horizon=HORIZON + 1,
    Q=1.0,
    R=0.0,
    R_delta=RTERM,
    lambda_g=1e-8 if args.noise == 0 else 1.0,
    reg_g="l2",
    lambda_y=None,
    u_min=-U_MAX,
    u_max=U_MAX,
    y_min=-X_MAX,
    y_max=X_MAX,
)
# the past window that leads to x0 with u_{-1} = 0 (do-mpc's initial previous input)
x_before = np.linalg.solve(A, x0)
statuses = []


def deepc_policy(t, x, u):
    u_ini = np.array([[u[t - 1] if t else 0.0]])
    y_ini = (x[t - 1] if t else x_before)[None, :]
    u_t = ctrl.make_step(u_ini, y_ini, np.zeros(4))
    statuses.append(ctrl.last_step_status)
    return float(u_t[0])


x_dpc, u_dpc = closed_loop(deepc_policy)

J_mpc, J_dpc = float(np.sum(x_mpc**2)), float(np.sum(x_dpc**2))
solved = sum(s == "solved" for s in statuses)
du = np.abs(np.diff(np.r_[0.0, u_dpc]))
print(
    f"do-mpc oscillating_masses_discrete: horizon {HORIZON}, {args.steps} steps, x0 = {x0.round(4)}"
)
print(f"model-based MPC (CasADi qrqp): closed-loop cost sum |x|^2 = {J_mpc:.8f}")
print(
    f"DeePC (y = x, T = 200, noise {args.noise:g}): closed-loop cost sum |x|^2 = {J_dpc:.8f}, "
    f"solved {solved}/{args.steps}"
)
print(
    f"relative difference {abs(J_dpc - J_mpc) / J_mpc:.2e}, max |u_DeePC - u_MPC| = "
    f"{np.abs(u_dpc - u_mpc).max():.2e}, max |u| = {np.abs(u_dpc).max():.4f}, "
    f"max |x|/bound = {(np.abs(x_dpc) / X_MAX).max():.4f}, max |du| = {du.max():.4f}"
)
