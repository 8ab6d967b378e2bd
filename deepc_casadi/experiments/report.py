"""What ``compare`` adds to its files beyond J: the metrics of a run, statistics, timings.

* :func:`full_metrics` — one run's figures for ``runs.csv``: the paper's J figures
  (:func:`~deepc_casadi.experiments.metrics.run_metrics`) and the stage cost, tail RMS of the
  noise-free output, ``Σ‖Δu‖²``, λ switching rate, steps to re-settle after a change and the
  blow-up flag;
* :func:`paired_sections` — the summary's statistics over the (data set, seed) pairs:
  Wilcoxon signed-rank tests against the baseline with Holm's correction, bootstrap intervals
  of medians, blow-up rates with Clopper-Pearson intervals, per-data-set medians;
* :class:`PhaseClock`, :func:`phase_section` — the time per phase (training per tuner,
  evaluation) and per step, for ``timings.csv`` and the summary.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager

import numpy as np

from .metrics import (
    input_variation,
    resettle_steps,
    run_metrics,
    switching_rate,
    tail_rms,
)
from .statistics import compare_paired, median_interval, paired_markdown, rate_interval

__all__ = [
    "TIMING_COLUMNS",
    "PAIRED_METRICS",
    "PhaseClock",
    "full_metrics",
    "paired_sections",
    "phase_section",
    "training_steps",
]

#: Columns of ``timings.csv``: one row per evaluation run and per training task.
TIMING_COLUMNS = [
    "phase",
    "tuner",
    "data_seed",
    "seed",
    "wall_s",
    "steps",
    "ms_per_step",
    "median_solve_ms",
    "cpu_s",
]

#: Figures the summary tests pairwise (key, title, what lower means).
PAIRED_METRICS = (
    ("stage_cost", "stage cost Σ‖y_true − r‖²_Q + ‖u‖²_R"),
    ("tail_rms", "tail RMS of y_true − r"),
    ("J_after", "mean J after the change (before, without one)"),
    ("du2", "Σ‖Δu‖²"),
)


def full_metrics(res: Mapping, sc) -> dict:
    """The figures of one run (``runs.csv``).

    Parameters
    ----------
    res : dict
        A run of :func:`~deepc_casadi.experiments.tasks.evaluate`.
    sc : Scenario
        Its scenario (window, change, settling rule, weights, blow-up threshold).

    Returns
    -------
    dict
        :func:`~deepc_casadi.experiments.metrics.run_metrics`' figures, then
        ``solved_share``, ``fallbacks``, ``stage_cost`` (noise-free output, the
        controller's ``Q`` and ``R``, from ``control_start`` on), ``tail_rms`` (noise-free
        output over the last tenth of the run, at least one window), ``du2``
        (``Σ‖Δu‖²`` from ``control_start``), ``switch_rate`` (λ_g), ``resettle_steps``
        (after the noise or plant change; NaN without one or if not re-settled),
        ``J_after`` (``J_mean_after``, else ``J_mean_before`` without a change),
        ``blowup`` (1.0 when ``max |y_true − r|`` over the last window exceeds the
        scenario's ``blowup`` or is not finite, else 0.0).
    """
    from .training import score_run

    met = run_metrics(
        res["y"],
        res["u"],
        res["r"],
        window=sc.window,
        change_step=sc.change_step,
        settle=sc.settle,
        y_true=res["y_true"],
        control_start=res["control_start"],
    )
    controlled = [o for o in res["outcome"] if o is not None]  # None: open loop
    met["solved_share"] = sum(o.ok for o in controlled) / max(len(controlled), 1)
    met["fallbacks"] = sum(not o.ok for o in controlled)
    steps = len(res["y"])
    start = int(res["control_start"])
    met["stage_cost"] = score_run(res, sc)
    met["tail_rms"] = tail_rms(res["y_true"], res["r"], tail=max(sc.window, steps // 10))
    met["du2"] = input_variation(res["u"], start=start)
    met["switch_rate"] = switching_rate(res["lambda_g"])
    ch = sc.change_step
    met["resettle_steps"] = (
        resettle_steps(res["y_true"], res["r"], change_step=ch) if ch and ch < steps else math.nan
    )
    after = met["J_mean_after"]
    met["J_after"] = after if math.isfinite(after) else met["J_mean_before"]
    dev = np.abs(np.asarray(res["y_true"]) - np.asarray(res["r"]))[-sc.window :]
    peak = float(dev.max()) if dev.size else math.nan
    met["blowup"] = float(not (math.isfinite(peak) and peak <= sc.blowup))
    return met


def training_steps(name: str, info: Mapping, sc) -> int:
    """Closed-loop steps a training made (0 when it runs none), for the time per step.

    Parameters
    ----------
    name : str
        The tuner's name.
    info : dict
        What its training returned (with ``budget``).
    sc : Scenario
        The scenario (λ_g grid, run length, Hunt's episode length).

    Returns
    -------
    int
        S-DeePC: budget × grid size; DeePC-Hunt: ``training_steps`` (epochs × episode
        length per start); best fixed: runs × run length; others 0.
    """
    if name == "sarsa":
        return int(info.get("budget", 0)) * int(sc.actions[2])
    if name == "hunt":
        starts = max(len(info.get("starts", [])), 1)
        return int(info.get("training_steps", 0)) * starts
    if name == "best_fixed":
        return int(info.get("runs", 0)) * int(sc.steps)
    return 0


def _fmt(v: float, digits: str = ".3g") -> str:
    return "—" if not math.isfinite(v) else f"{v:{digits}}"


def paired_sections(sc, tuners: Sequence[str], labels: Mapping, per: Mapping) -> list[str]:
    """The summary's statistics over the (data set, seed) pairs, as Markdown lines.

    Parameters
    ----------
    sc : Scenario
        The scenario (for the blow-up threshold in the text).
    tuners : sequence of str
        The ranked tuners; the baseline is ``"fixed"`` when present, else the first.
    labels : dict
        Row label per tuner.
    per : dict of str to list of dict
        Per tuner, :func:`full_metrics` of every run (with ``data_seed``), in the same
        (data set, seed) order for every tuner.

    Returns
    -------
    list of str
        Sections: medians with 95 % bootstrap intervals, blow-up rates with exact
        intervals, per-data-set medians, and Wilcoxon signed-rank tests against the baseline
        (Holm-corrected within each metric's family).
    """
    base = "fixed" if "fixed" in tuners else tuners[0]
    n = len(per[tuners[0]])
    lines = [
        "## Statistics over data sets and seeds",
        "",
        f"{n} (data set, seed) pairs per tuner. Medians with 95 % bootstrap percentile "
        "intervals (9999 resamples, seeded). Blown up: max |y_true − r| over the last window "
        f"> {sc.blowup:g} (or not finite); rate with its exact Clopper-Pearson 95 % interval.",
        "",
        "| tuner | " + " | ".join(t for _, t in PAIRED_METRICS) + " | blown up | rate [95 %] |",
        "|---|" + "---|" * (len(PAIRED_METRICS) + 2),
    ]
    for tu in tuners:
        cells = []
        for key, _ in PAIRED_METRICS:
            mi = median_interval([r[key] for r in per[tu]], seed=0)
            cells.append(f"{_fmt(mi.median)} [{_fmt(mi.low)}, {_fmt(mi.high)}]")
        k = int(sum(r["blowup"] for r in per[tu]))
        ri = rate_interval(k, len(per[tu]))
        lines.append(
            f"| {labels[tu]} | " + " | ".join(cells) + f" | {k}/{ri.n} | "
            f"{ri.rate:.2f} [{ri.low:.2f}, {ri.high:.2f}] |"
        )
    seeds = sorted({r["data_seed"] for r in per[tuners[0]]})
    lines += [
        "",
        "Per data set: median tail RMS of y_true − r over the noise seeds, (blown up / runs).",
        "",
        "| tuner | " + " | ".join(f"data set {d}" for d in seeds) + " |",
        "|---|" + "---|" * len(seeds),
    ]
    for tu in tuners:
        cells = []
        for d in seeds:
            rr = [r for r in per[tu] if r["data_seed"] == d]
            med = float(np.median([r["tail_rms"] for r in rr]))
            cells.append(f"{_fmt(med)} ({int(sum(r['blowup'] for r in rr))}/{len(rr)})")
        lines.append(f"| {labels[tu]} | " + " | ".join(cells) + " |")
    others = [tu for tu in tuners if tu != base]
    if others:
        lines += [
            "",
            f"Paired Wilcoxon signed-rank tests against **{labels[base]}** (same data set and "
            "noise; a − b < 0: the tuner is lower), Holm-corrected over the tuners for each "
            "figure at 5 %. With n pairs the smallest two-sided p is 2/2ⁿ.",
        ]
        for key, title in PAIRED_METRICS[:3]:
            samples = {tu: [r[key] for r in per[tu]] for tu in (base, *others)}
            tests = compare_paired(samples, base)
            lines += ["", f"{title}:", "", paired_markdown(tests, key)]
    lines.append("")
    return lines


class PhaseClock:
    """Wall-clock seconds of named phases (``with clock.phase("training"): ...``)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Time the block and add its seconds to ``seconds[name]``.

        Parameters
        ----------
        name : str
            The phase.

        Yields
        ------
        None
        """
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0


def _load() -> str:
    try:
        return " ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:  # not on every platform
        return "unknown"


def phase_section(clock: PhaseClock, timing_rows: Sequence[Sequence], sc) -> str:
    """The summary's time per phase and per step (the figures of ``timings.csv``).

    Parameters
    ----------
    clock : PhaseClock
        Elapsed seconds of the phases (``training``, ``evaluation``, ``reference``).
    timing_rows : sequence of rows
        The rows of ``timings.csv`` (:data:`TIMING_COLUMNS`).
    sc : Scenario
        The scenario (not used beyond the title).

    Returns
    -------
    str
        A Markdown section: per phase and tuner the tasks, the summed task wall and CPU
        seconds, the median ms per closed-loop step; then the elapsed seconds of each
        phase, the CPU seconds of this run's tasks and the load average.
    """
    groups: dict[tuple[str, str], list] = {}
    for row in timing_rows:
        phase = str(row[0]).split(":")[0]
        groups.setdefault((phase, str(row[1])), []).append(row)
    lines = [
        "## Time per phase",
        "",
        "| phase | tuner | tasks | task seconds (sum) | CPU seconds (sum) | ms per step (median) |",
        "|---|---|---|---|---|---|",
    ]
    cpu_all = 0.0
    for (phase, tu), rows in groups.items():
        loaded = sum("(loaded)" in str(r[0]) for r in rows)
        secs = float(np.nansum([float(r[4]) for r in rows]))
        cpu = float(np.nansum([float(r[8]) for r in rows if len(r) > 8]))
        # a loaded training ran in an earlier command: not this run's work
        fresh = [float(r[8]) for r in rows if len(r) > 8 and "(loaded)" not in str(r[0])]
        cpu_all += float(np.nansum(fresh))
        per_step = [float(r[6]) for r in rows if math.isfinite(float(r[6]))]
        note = f" ({loaded} loaded)" if loaded else ""
        lines.append(
            f"| {phase} | {tu} | {len(rows)}{note} | {secs:.1f} | {cpu:.1f} | "
            f"{_fmt(float(np.median(per_step)) if per_step else math.nan)} |"
        )
    elapsed = ", ".join(f"{k} {v:.1f} s" for k, v in clock.seconds.items())
    lines += [
        "",
        f"Elapsed per phase (with the run's parallelism): {elapsed}. CPU seconds of the "
        f"tasks (user + system, in the processes that ran them): {cpu_all:.0f}; the load "
        f"average at the end: {_load()}.",
        "",
    ]
    return "\n".join(lines)
