"""Every script in examples/ runs and does what its docs page says (so the examples never rot).

Each runs in a subprocess from a temporary directory, with the Agg backend and small sizes.
"""

import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_example(name: str, *args: str, cwd: pathlib.Path) -> str:
    env = dict(os.environ, MPLBACKEND="Agg", OPENBLAS_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def numbers(line: str) -> list[float]:
    return [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", line)]


def test_every_example_has_a_test():
    tested = {"first_controller.py", "custom_plant.py", "custom_tuner.py"}
    tested |= {"compare_tuners_small.py", "measure_export.py", "gym_agent.py"}
    tested |= {"oscillating_masses.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_first_controller(tmp_path):
    out = run_example("first_controller.py", "--steps", "250", "--out", str(tmp_path), cwd=tmp_path)
    lines = out.splitlines()
    assert numbers(lines[0])[0] == 0  # failed steps
    y_final, r_final = numbers(lines[1].split("reference")[0]), numbers(lines[1].split(":")[-1])
    assert r_final == [0.05, 0.0064]  # the set-point step of the script, reached
    assert abs(y_final[0] - 0.05) < 5e-3 and abs(y_final[1] - 0.0064) < 2e-3
    png = (tmp_path / "first_controller.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.slow
def test_custom_plant(tmp_path):
    out = run_example("custom_plant.py", "--steps", "200", cwd=tmp_path)
    lines = out.splitlines()
    assert lines[0] == "2 1 1 0.1"  # nx, nu, ny, dt of the discretised mass-spring-damper
    for line, plant in zip(lines[1:], ("mass_spring", "pendulum"), strict=True):
        assert line.startswith(plant)
        failed, err = numbers(line.split(":", 1)[1])[0], numbers(line)[-1]
        assert failed == 0
        assert err < 1e-2  # settled at the set-point (0.5 and 0) to within 1 % / 0.01 rad


def test_custom_tuner(tmp_path):
    out = run_example("custom_tuner.py", "--steps", "250", cwd=tmp_path)
    first, second = out.splitlines()
    failed, n_small, n_large = numbers(first)
    assert failed == 0
    # the transient from x0 = [0.05, 0] uses the small weight, the settled loop the large one
    assert n_small >= 5 and n_large >= 100 and n_small + n_large == 248
    assert numbers(second)[-1] < 1e-2  # regulated to the noise level


@pytest.mark.slow
def test_compare_tuners_small(tmp_path):
    out = run_example("compare_tuners_small.py", "--steps", "200", cwd=tmp_path)
    rows = out.splitlines()[1:]
    assert [r.split()[0] for r in rows] == ["fixed", "Hanke-Raus", "DeePC-Hunt", "S-DeePC"]
    fixed = numbers(rows[0].split(None, 2)[2])
    assert fixed[0] == 0.03  # mean λ_g of FixedTuner(0.03)
    for row in rows:
        assert numbers(row)[-1] == 0  # no unsolved step


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc (as tests/test_export.py)")
def test_measure_export_quick(tmp_path):
    out = run_example("measure_export.py", str(tmp_path / "m"), "--quick", cwd=tmp_path)
    header, row = out.splitlines()
    assert header.startswith("reg_g bounds n n_in")
    reg, bounded, n, n_in = row.split()[:4]
    assert (reg, bounded) == ("l2", "False")
    # reduced primal of the paper system: rank [Up; Yp; Uf; Yf] = (m+p)L = 56 β, σ⁺, σ⁻ (8) ≥ 0
    assert int(n) == 64 and int(n_in) == 8
    exported = {p.name for p in (tmp_path / "m" / "l2").iterdir()}
    assert {"main.c", "deepc_qp_data.c", "prog-O0"} <= exported


def test_gym_agent_is_a_row_of_the_comparison(tmp_path):
    pytest.importorskip("gymnasium")
    out = run_example("gym_agent.py", "--steps", "200", "--episodes", "1", cwd=tmp_path)
    lines = [ln for ln in out.splitlines() if ln.startswith("|")]
    seps = [i for i, ln in enumerate(lines) if ln.startswith("|---")] + [len(lines) + 1]
    rows = lines[seps[0] + 1 : seps[1] - 1]  # the results table: up to the next one's header
    labels = [r.split("|")[1].strip() for r in rows]
    assert labels[0].startswith("fixed") and labels[-1] == "Q-learning agent (Gymnasium)"
    assert rows[-1].rstrip().endswith("100.0 % |")  # every controlled step solved


def test_oscillating_masses_reproduces_do_mpc(tmp_path):
    """do-mpc's oscillating_masses_discrete with DeePC on noise-free data of the plant: every
    step solved and the closed loop equal to the model-based MPC's (Coulson's equivalence
    with the rate weight, |u| <= 0.5 active)."""
    out = run_example("oscillating_masses.py", "--steps", "15", cwd=tmp_path)
    head, mpc_line, deepc_line, diff_line = out.splitlines()
    assert "horizon 7, 15 steps" in head
    assert numbers(head.split("=")[1]) == [1.0337, -0.0715, 1.953, -2.8113]  # seed 99
    J_mpc = numbers(mpc_line.split("sum |x|^2 =")[1])[0]
    J_dpc = numbers(deepc_line.split("sum |x|^2 =")[1])[0]
    assert deepc_line.endswith("solved 15/15")
    assert J_dpc == pytest.approx(J_mpc, rel=1e-6)
    rel, u_diff, u_max, x_ratio, _ = numbers(diff_line)
    assert rel < 1e-6 and u_diff < 1e-6
    assert u_max == pytest.approx(0.5, abs=1e-9) and x_ratio <= 1.0
