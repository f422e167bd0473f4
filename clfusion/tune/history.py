"""What ``clfusion tune`` leaves beside ``best_params.json`` so a study can be judged, not just
its winner used: ``trials.csv`` (every trial: number, state, value, its A_D per seed, each
parameter), Optuna's optimisation history (``history.png``) and parameter importances
(``importance.png``), drawn with Optuna's matplotlib backend.

Parameter importances (Optuna's default fANOVA evaluator) need at least two completed trials
and a searched parameter that took more than one value; where they cannot be computed the
figure is left out and a note says why (a study of one trial is a valid study, not an error).
"""

from __future__ import annotations

import csv
import functools
import io
import json
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from clfusion.core.files import atomic_write

TRIALS_FILE = "trials.csv"
HISTORY_FIGURE = "history.png"
IMPORTANCE_FIGURE = "importance.png"
#: what the figures call the objective
TARGET = "validation A_D (%)"
#: seed of the fANOVA evaluator's random forest
IMPORTANCE_SEED = 0


def trials_csv(study: Any) -> str:
    """Every trial of ``study`` as CSV: ``number``, ``state``, ``value`` (empty unless
    complete), ``A_D_per_seed`` (JSON list), ``worker``, ``duration_s``, then one
    ``param_<name>`` column per parameter any trial sampled (empty where a trial has none)."""
    trials = sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)
    names = sorted({name for t in trials for name in t.params})
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(
        ["number", "state", "value", "A_D_per_seed", "worker", "duration_s"]
        + [f"param_{n}" for n in names]
    )
    for t in trials:
        per_seed = t.user_attrs.get("A_D_per_seed")
        duration = t.duration.total_seconds() if t.duration is not None else None
        writer.writerow(
            [
                t.number,
                t.state.name,
                "" if t.value is None else repr(float(t.value)),
                "" if per_seed is None else json.dumps(per_seed),
                t.user_attrs.get("worker", ""),
                "" if duration is None else f"{duration:.3f}",
            ]
            + [_cell(t.params.get(n)) for n in names]
        )
    return text.getvalue()


def _cell(value: Any) -> str:
    """A parameter's CSV cell: empty when the trial did not sample it."""
    return "" if value is None else str(value)


def importance_problem(study: Any) -> str:
    """Why parameter importances cannot be computed for ``study`` (empty when they can)."""
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(done) < 2:
        return f"it needs at least 2 completed trials, the study has {len(done)}"
    varied = [
        name
        for name in {n for t in done for n in t.params}
        if len({json.dumps(t.params.get(name), default=str) for t in done}) > 1
    ]
    if not varied:
        return "no searched parameter took more than one value"
    if len({t.value for t in done}) < 2:
        return "every completed trial has the same value"
    return ""


def write_history(study: Any, out: Path) -> tuple[list[Path], list[str]]:
    """``trials.csv`` and the two figures in ``out``; the paths written and a note for each
    figure that could not be drawn (the others are written all the same)."""
    out = Path(out)
    written = [atomic_write(out / TRIALS_FILE, trials_csv(study))]
    notes: list[str] = []
    import matplotlib

    # headless, whatever the user's default backend: nothing is shown, only saved (Optuna's
    # plots draw through pyplot, so its backend is the process's)
    matplotlib.use("Agg")
    import optuna
    from optuna.visualization import matplotlib as optuna_plots

    if any(t.value is not None for t in study.get_trials(deepcopy=False)):
        history = functools.partial(optuna_plots.plot_optimization_history, target_name=TARGET)
        figure = _draw(history, study, out / HISTORY_FIGURE)
        written += [figure] if isinstance(figure, Path) else []
        notes += [] if isinstance(figure, Path) else [f"no {HISTORY_FIGURE}: {figure}"]
    else:
        notes.append(f"no {HISTORY_FIGURE}: the study has no completed trial")
    problem = importance_problem(study)
    if problem:
        notes.append(f"no {IMPORTANCE_FIGURE}: parameter importances not computed, {problem}")
        return written, notes
    # seeded: fANOVA fits a random forest, and the same study should give the same figure
    evaluator = optuna.importance.FanovaImportanceEvaluator(seed=IMPORTANCE_SEED)
    importances = functools.partial(
        optuna_plots.plot_param_importances, evaluator=evaluator, target_name=TARGET
    )
    figure = _draw(importances, study, out / IMPORTANCE_FIGURE)
    written += [figure] if isinstance(figure, Path) else []
    notes += [] if isinstance(figure, Path) else [f"no {IMPORTANCE_FIGURE}: {figure}"]
    return written, notes


def _draw(plot: Callable[[Any], Any], study: Any, path: Path) -> Path | str:
    """One Optuna matplotlib plot saved as PNG (atomically): the path, or why it failed (a
    figure is a by-product of the study: its failure must not cost the user the results)."""
    import matplotlib.pyplot as plt
    import optuna

    try:
        with warnings.catch_warnings():  # the matplotlib backend is marked experimental
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            axes = plot(study)
        fig = axes.figure if hasattr(axes, "figure") else axes.flat[0].figure
    except Exception as exc:
        return f"Optuna could not draw it ({type(exc).__name__}: {' '.join(str(exc).split())})"
    try:
        return atomic_write(
            path, lambda tmp: fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
        )
    finally:
        plt.close(fig)
