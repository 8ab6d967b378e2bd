"""Two ways to bring your own plant: a python-control system and a nonlinear ODE.

Run from the repository root: ``python examples/custom_plant.py [--steps 200]``.
"""

import argparse

import casadi as ca
import control
import numpy as np

from deepc_casadi import DeePC, simulate
from plants import GaussianNoise, collect_data, from_ode, from_statespace

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=200)
args = parser.parse_args()

# --- 1. a python-control model: a mass-spring-damper, force in, position out --------------
m, k, c = 1.0, 2.0, 0.4  # kg, N/m, N·s/m
msd = control.ss(control.tf([1.0], [m, c, k]))  # continuous time
spring = from_statespace(msd, dt=0.1, name="mass_spring")  # zero-order hold, 10 Hz
print(spring.nx, spring.nu, spring.ny, spring.dt)  # 2 1 1 0.1


# --- 2. a nonlinear ODE: a damped pendulum, torque in, angle out (CasADi integrates it) ----
def pendulum(x, u):
    theta, omega = x[0], x[1]
    return ca.vertcat(omega, -9.81 * ca.sin(theta) - 0.5 * omega + u[0])


pend = from_ode(pendulum, lambda x: x[0], nx=2, nu=1, dt=0.05, integrator="rk4", name="pendulum")
x_next, y = pend.step([0.1, 0.0], [0.0])  # the plant is a casadi.Function (x, u) -> (x+, y)

# --- the same DeePC recipe works on both -------------------------------------------------
# (the spring holds y = 0.5 with the force u = k·0.5: give it as u_ref, else R pulls u to 0)
for plant, x0, r, u_r in [(spring, [0.0, 0.0], 0.5, k * 0.5), (pend, [0.3, 0.0], 0.0, 0.0)]:
    u_d, y_d = collect_data(plant, T=300, variance=1.0, noise=GaussianNoise(1e-6), seed=0)
    ctrl = DeePC(
        u_d, y_d, T_ini=4, horizon=20, Q=10.0, R=0.1, reg_g="l2", lambda_g=1e-2, reg_y="l2"
    )
    res = simulate(
        plant,
        ctrl,
        steps=args.steps,
        reference=r,
        u_ref=[u_r],
        x0=x0,
        noise=GaussianNoise(1e-6),
        seed=1,
    )
    err = np.abs(res.y_true[-20:, 0] - r).max()
    print(f"{plant.name}: failed steps {res.n_failed}, |y - r| over the last 20 steps {err:.2e}")
