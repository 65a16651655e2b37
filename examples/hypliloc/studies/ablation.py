"""The paper's ablation tables (Tables 3, 4, 5 and the supplement's outlier filter) on the simulated city.

Every row of the paper's Table 3 (modules), Table 4 (constraints on the metric M) and Table 5 (input modalities,
BEV included) is a key of ``hypliloc.model.ABLATIONS``. For each selected row and seed this script trains the
``tiny`` training preset with that variant on one shared simulated city, evaluates its ``best.pt`` (chosen on the
validation run) on the test runs, and writes per table a markdown file with the mean +- sample std over seeds of
the four pose statistics (mean / median translation error in metres, mean / median rotation error in degrees)
beside the paper's Full-8 mean errors for the same row (the paper's numbers, ``TABLES``, not ours).

Data: one simulation (``--data``, default ``data/sim8``: the city the committed tables used, the recipe's ``[city]``:
the default city with 8 training runs and a scan a second, fewer than the demo's) and one
preprocessing cache per input setting: the spherical image only, or spherical + BEV images for the rows that use a
BEV (the cache directory name carries the settings' hash, see ``hypliloc.data.preprocess``).

Runs: ``OUT/<run>/seed<k>/train`` (``hypliloc train`` output) and ``OUT/<run>/seed<k>/eval/metrics.json``
(``hypliloc evaluate`` output). Rows whose resolved model configuration is the same network share one run: the
paper reuses them too (its full model is ``+ learnable metric`` in Table 3, ``no constraint`` in Table 4 and
``3D + Sph.`` in Table 5; ``+ feature fusion block`` is ``w/o M``; ``+ global graph attention`` is ``3D`` alone).
The run (``<run>``) is named after the first of the equal variants in ``VARIANT_ORDER``.

Resumable: a run whose ``metrics.json`` exists is not retrained; a run with a ``last.pt`` short of its epochs
resumes exactly (``hypliloc.train.train(resume=True)``); a run made with another configuration (other epochs,
seed, ...) is refused with a ValueError, never mixed in.

Records (``--record DIR``, committed as ``docs/runs/ablation``): after each run has trained and been evaluated,
its record is written to ``DIR/<run>/seed<k>/`` (``hypliloc.record.write_run_record``: ``metrics.json``,
``run.json``, ``epochs.csv``, ``config.toml``, plus the study's ``timing.json``; paths relative to the directory
the script runs in, the repository root; never a checkpoint). The record is staged beside its place and renamed
into it, so a record directory is whole or absent (a kill during the copy can leave a hidden
``.seed<k>.*.partial`` directory beside it: remove it). A run whose record exists is done: it is neither trained
nor read from ``OUT``, so an empty ``OUT`` on another machine skips it; a run finished in ``OUT`` but not yet
recorded is recorded without training. A record made with another configuration (its ``run.json`` ``configs``
``train`` / ``model`` or its ``config.toml`` against the run's resolved ``TrainConfig``, compared as
``hypliloc.study.run_state`` compares a run directory, the device aside) or an incomplete one is refused with a
ValueError naming the fields or files, never mixed in, both before anything trains and whenever the tables are
written. With ``--record`` every table (and ``summary.json``) is computed from the records, so the tables of a
study continued on several machines hold every recorded run; a row without a record reads "not recorded".
Without ``--record`` the tables come from the run directories in ``OUT`` (a row without a run: "not yet run").

Stopping and continuing on another machine: stop the script at any time (a run being trained is lost on that
machine unless ``OUT`` travels too), commit ``DIR`` (``git add docs/runs/ablation``), and on the other machine run
the same command on a fresh clone: recorded runs are skipped, the others are trained and recorded. Two machines
may run disjoint parts at once (``--tables`` / ``--variants`` / ``--seeds``; each run's record is its own
directory, so their commits merge); the derived files (tables, ``summary.json``, ``timings.json``) stay in
``OUT`` and are regenerated from the records.

Docs (``--docs FILE``, with ``--record``): each table is written into ``FILE`` between ``<!-- ablation-table3:begin
-->`` and ``<!-- ablation-table3:end -->`` (``ablation-table4``, ``ablation-table5``, ``ablation-outlier``;
``benchmarks.doc_markers``) as the command line that makes it and the table of the markdown file, from the
records: the blocks of the selected tables and the outlier filter's, once before training (so the markers are
checked before hours of training) and after every recorded run. :func:`docs_mismatches` (for a docs test) checks
that every line and cell between those markers is what the records give. ``--report-only`` trains nothing: it
records the finished runs of ``OUT`` that have no record yet and writes the tables (and ``--docs``).

Outputs in ``OUT``: ``table3.md``, ``table4.md``, ``table5.md`` (the selected ones), ``outlier.md`` (the
supplement's table for the full model, when it was run; with ``--record`` always), ``summary.json`` (every run's
statistics and the aggregates) and ``timings.json`` (wall seconds per finished run, from which the remaining time
is estimated; with ``--record`` the records' ``timing.json`` count too).

A study of another base network: ``--model KEY=VALUE ...`` (``ModelConfig`` fields, e.g. ``"sa_radii=(8.0,16.0)"``)
changes the tiny model preset under every row (each row's own overrides still apply on top; ``modalities`` and
``bev_shape`` are the rows' business and refused). Give it its own ``--out`` (and ``--record``): the runs record
their whole model configuration, so a directory of the plain preset's runs refuses them.

Usage::

    python -m examples.hypliloc.studies.ablation [--tables table3 table4 table5] [--variants NAME ...]
        [--seeds 3] [--epochs N] [--model KEY=VALUE ...] [--out runs/ablation] [--data data/sim8]
        [--record docs/runs/ablation] [--docs docs/results.md] [--report-only] [--dry-run]

The study's recipe (the training preset, epochs, seeds and the fields its runs were trained with) is the committed
TOML file ``recipes/ablation.toml`` beside this script (:func:`load_recipe`).

The committed study (all three tables, 3 seeds, 8 epochs, 45 trainings; the same command continues it, on any
machine, from the records committed so far)::

    python -m examples.hypliloc.studies.ablation --record docs/runs/ablation --docs docs/results.md
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

from hypliloc.config import TrainConfig, get_preset, parse_key_values
from hypliloc.model.config import ABLATIONS, MODEL_PRESETS, ModelConfig, bev_shape_for
# the study machinery (run state, train + evaluate, mean / std); the hyperbolic_branch study reaches it here too
from hypliloc.study import (TIMING_FILE, estimate_remaining, format_mean_std, mean_std, record_state, run_state,
                            shared_name, train_and_evaluate, write_record)

# the tables written into a docs file: a public tool of the repository (benchmarks/__init__.py), importable from
# the repository root, where this study runs
from benchmarks.doc_markers import write_between_markers

from . import recipe

#: the study's recipe, committed beside this script: the training preset every run starts from, epochs and seeds
#: unless ``--epochs`` / ``--seeds`` are given, and the TrainConfig, preprocessing, ModelConfig and SimConfig
#: fields the committed tables were trained with (the file says what each differs from and why)
RECIPE_FILE = recipe.RECIPES / "ablation.toml"
#: the recipe's keys and their TOML types
RECIPE_KEYS = {"preset": str, "epochs": int, "seeds": int, "training": dict, "preprocess": dict, "model": dict,
               "city": dict}


def load_recipe(path: str | Path = RECIPE_FILE) -> dict:
    """The recipe in the TOML file ``path``: ``{"preset", "epochs", "seeds", "training", "preprocess", "model",
    "city"}`` (:data:`RECIPE_KEYS`), arrays as tuples (``recipe.load``).

    Raises:
        ValueError: ``path`` is not TOML, lacks a key or has another, holds a value of another type or a count
            below 1, or names a ``training`` field that ``TrainConfig`` lacks or a ``model`` field that
            ``ModelConfig`` lacks (each naming the file and the value).
    """
    data = recipe.load(path, RECIPE_KEYS)
    recipe.check_fields(path, "training", data["training"], TrainConfig)
    recipe.check_fields(path, "model", data["model"], ModelConfig)
    return data


RECIPE = load_recipe()
TRAIN_PRESET = RECIPE["preset"]
DEFAULT_EPOCHS = RECIPE["epochs"]
DEFAULT_SEEDS = RECIPE["seeds"]
STUDY_TRAINING = RECIPE["training"]
STUDY_PREPROCESS = RECIPE["preprocess"]
STUDY_MODEL = RECIPE["model"]
STUDY_CITY = RECIPE["city"]
STATS = ("t_mean", "t_median", "r_mean", "r_median")


@dataclass(frozen=True)
class Row:
    """One row of a paper table: the ``ABLATIONS`` key, the paper's label, and its Full-8 mean errors (m, deg)."""

    variant: str
    label: str
    paper_t: float
    paper_r: float


#: Tables 3, 4, 5 (Oxford Radar, Full-8 test route, mean translation / rotation error), named as docs/results.md
#: names them: "table4" is the metric-constraint table and "table5" the modality table; in the paper's printed
#: numbering (the order of the captions in its source) those are Table 5 (tab:metric) and Table 4 (tab:projection).
TABLES: dict[str, tuple[Row, ...]] = {
    "table3": (
        Row("base", "base model", 9.78, 1.99),
        Row("+ga", "+ global graph attention", 8.91, 1.74),
        Row("+sph", "+ spherical-projection backbone", 7.26, 1.36),
        Row("+fusion", "+ feature fusion block", 6.19, 1.13),
        Row("+metric", "+ learnable metric (full model)", 5.82, 0.97),
        Row("no_hyperbolic", "full model w/o hyperbolic branch", 6.57, 1.19),
        Row("no_euclidean", "full model w/o Euclidean branch", 6.24, 1.16),
    ),
    "table4": (
        Row("metric_none", "w/o M", 6.19, 1.13),
        Row("metric_riemannian", "Riemannian", 6.34, 1.28),
        Row("metric_positive_definite", "positive definite", 6.18, 1.13),
        Row("metric_symmetric", "symmetric", 6.02, 1.24),
        Row("metric_free", "no constraint", 5.82, 0.97),
    ),
    "table5": (
        Row("3d", "3D", 8.91, 1.74),
        Row("sph", "Sph.", 8.94, 2.18),
        Row("bev", "BEV", 9.46, 2.33),
        Row("3d+sph", "3D + Sph.", 5.82, 0.97),
        Row("3d+bev", "3D + BEV", 9.44, 1.80),
        Row("sph+bev", "Sph. + BEV", 6.77, 1.02),
        Row("3d+sph+bev", "3D + Sph. + BEV", 6.32, 1.01),
    ),
}
TABLE_TITLES = {
    "table3": "Table 3: modules",
    "table4": "table4: constraints on the learnable metric M (the paper's tab:metric, its printed Table 5)",
    "table5": "table5: input modalities, one modality without fusion (the paper's tab:projection, its Table 4)",
}
#: the supplement's "Performance After Outlier Filtering" on Full-8: threshold (m, None = unfiltered) ->
#: (mean translation error m, mean rotation error deg, remaining poses %)
PAPER_OUTLIER_FULL8: dict[float | None, tuple[float, float, float]] = {
    None: (5.82, 0.97, 100.0),
    25.0: (5.37, 0.88, 99.5),
    10.0: (5.10, 0.82, 98.6),
    7.0: (5.03, 0.79, 98.1),
    5.0: (4.96, 0.77, 97.4),
    3.0: (4.85, 0.75, 95.2),
    1.0: (4.57, 0.66, 72.4),
}
#: the variant whose runs give the outlier-filter table (the full model)
FULL_MODEL = "+metric"
#: every variant of the three tables in table order (the first of equal networks names the shared run)
VARIANT_ORDER: tuple[str, ...] = tuple(dict.fromkeys(r.variant for rows in TABLES.values() for r in rows))


def _log(msg: str) -> None:
    print(f"[ablation] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------------------------
# configurations


#: ModelConfig fields the rows themselves set, so a study's base ``model`` overrides may not
ROW_FIELDS = ("modalities", "bev_shape")


def check_base_model(model: dict | None) -> dict:
    """The study's base ``ModelConfig`` overrides (``--model``), checked: known fields, not ``ROW_FIELDS``, and a
    valid configuration once applied to the tiny model preset."""
    model = dict(model or {})
    taken = sorted(set(model) & set(ROW_FIELDS))
    if taken:
        raise ValueError(f"--model may not set {taken}: every row of the tables sets its own modalities")
    fields = {f.name for f in dataclasses.fields(_tiny_model())}
    unknown = sorted(set(model) - fields)
    if unknown:
        raise ValueError(f"--model: unknown ModelConfig field(s) {unknown}; fields: {sorted(fields)}")
    _base_model(model)  # ModelConfig validates the values
    return model


def _tiny_model():
    """The study's model: the tiny model preset with ``STUDY_MODEL``."""
    return dataclasses.replace(MODEL_PRESETS[get_preset(TRAIN_PRESET).model], **STUDY_MODEL)


def _base_model(model: dict | None):
    """The tiny model preset with the study's base overrides (unchecked: callers pass checked ones)."""
    return dataclasses.replace(_tiny_model(), **(model or {}))


def variant_overrides(variant: str, model: dict | None = None) -> dict:
    """``ModelConfig`` overrides of the tiny model preset that make ``variant`` on the study's base ``model``
    overrides (the row's own on top; a BEV row gets the BEV shape)."""
    if variant not in ABLATIONS:
        raise ValueError(f"unknown variant {variant!r}; choose from {list(VARIANT_ORDER)}")
    overrides = {**STUDY_MODEL, **check_base_model(model), **ABLATIONS[variant]}
    if "bev" in overrides.get("modalities", ()):
        overrides.setdefault("bev_shape", bev_shape_for(overrides["modalities"], _tiny_model().bev_shape))
    return overrides


def uses_bev(variant: str) -> bool:
    return "bev" in variant_overrides(variant).get("modalities", ())


def variant_config(
    variant: str, seed: int, epochs: int, device: str = "auto", model: dict | None = None
) -> TrainConfig:
    """The ``TrainConfig`` of one run: the tiny preset, the study's base ``model`` overrides and the variant's,
    ``seed``, ``epochs``.

    BEV rows preprocess spherical + BEV images (``preprocess={"projection": "sph+bev"}``), the others the spherical
    image only, so every row of a given input setting reads the same cache.
    """
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be an int >= 1, got {epochs!r}")
    preprocess = {"projection": "sph+bev" if uses_bev(variant) else "sph", **STUDY_PREPROCESS}
    return get_preset(
        TRAIN_PRESET,
        model_overrides=variant_overrides(variant, model),
        preprocess=preprocess,
        seed=seed,
        epochs=epochs,
        device=device,
        **STUDY_TRAINING,
    )


def canonical_variant(variant: str, model: dict | None = None) -> str:
    """The first variant in ``VARIANT_ORDER`` whose network (on the base ``model`` overrides) equals
    ``variant``'s: the name of their shared run."""
    return shared_name(variant, VARIANT_ORDER, _base_model(check_base_model(model)).variant)


def select_variants(tables: list[str], variants: list[str] | None) -> list[str]:
    """The variants of ``tables`` (all of their rows, or only those in ``variants``), in table order."""
    for t in tables:
        if t not in TABLES:
            raise ValueError(f"unknown table {t!r}; choose from {sorted(TABLES)}")
    in_tables = [r.variant for t in tables for r in TABLES[t]]
    if variants:
        unknown = [v for v in variants if v not in in_tables]
        if unknown:
            raise ValueError(f"variant(s) {unknown} are not rows of {tables}; their rows: {in_tables}")
        return [v for v in dict.fromkeys(in_tables) if v in variants]
    return list(dict.fromkeys(in_tables))


# ---------------------------------------------------------------------------------------------------------------
# one run


def run_dir(out: Path, variant: str, seed: int, model: dict | None = None) -> Path:
    return Path(out) / canonical_variant(variant, model) / f"seed{seed}"


def study_config(variant: str, seed: int, epochs: int, device: str = "auto", model: dict | None = None,
                 overrides: dict | None = None) -> TrainConfig:
    """:func:`variant_config` with ``overrides`` (TrainConfig fields, tests' small batches) on top: the
    configuration a run of the study, and its record, must have."""
    cfg = variant_config(variant, seed, epochs, device, model)
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


# ---------------------------------------------------------------------------------------------------------------
# records (``--record DIR``)

#: the study's own file in a record beside hypliloc.record.RUN_FILES: the run's seconds (as in ``timings.json``)


def record_dir(record: Path, variant: str, seed: int, model: dict | None = None) -> Path:
    """``DIR/<run>/seed<k>``: the record of ``variant``'s run (the shared run's name, as :func:`run_dir`)."""
    return Path(record) / canonical_variant(variant, model) / f"seed{seed}"


def collect_records(record: Path, seeds: list[int], config_of, model: dict | None = None) -> dict[str, dict[int, dict]]:
    """``{variant: {seed: the record's metrics.json}}`` for every row of every table with a record in ``record``;
    ``config_of(run, seed)`` is the ``TrainConfig`` each record must have (:func:`record_state` raises for
    another)."""
    results: dict[str, dict[int, dict]] = {}
    read: dict[tuple[str, int], dict | None] = {}
    for variant in VARIANT_ORDER:
        run = canonical_variant(variant, model)
        for s in seeds:
            if (run, s) not in read:
                directory = record_dir(record, run, s, model)
                done = record_state(directory, config_of(run, s)) == "done"
                read[(run, s)] = json.loads((directory / "metrics.json").read_text()) if done else None
            if read[(run, s)] is not None:
                results.setdefault(variant, {})[s] = read[(run, s)]
    return results


def record_timings(record: Path, seeds: list[int], model: dict | None = None) -> dict[str, dict]:
    """``{"<run>/seed<k>": timing.json}`` of the records in ``record`` that have one (unchecked: for estimates)."""
    timings = {}
    for run in dict.fromkeys(canonical_variant(v, model) for v in VARIANT_ORDER):
        for s in seeds:
            path = record_dir(record, run, s, model) / TIMING_FILE
            if path.is_file():
                timings[f"{run}/seed{s}"] = json.loads(path.read_text())
    return timings


# ---------------------------------------------------------------------------------------------------------------
# aggregation and tables

#: a cell without a run: from the run directories ("not yet run", today's tables) or from the records
NOT_RUN, NOT_RECORDED = "not yet run", "not recorded"


def aggregate(per_seed: dict[int, dict]) -> dict:
    """``{stat: {"mean", "std", "values"}}`` over the seeds' metrics.json ``mean`` dicts (plus the baseline's)."""
    out: dict = {"seeds": sorted(per_seed)}
    for key in ("mean", "baseline"):
        out[key] = {}
        for stat in STATS:
            values = [float(per_seed[s][key][stat]) for s in sorted(per_seed)]
            m, sd = mean_std(values)
            out[key][stat] = {"mean": m, "std": sd, "values": values}
    return out


def _cell(values: list[float], missing: str, digits: int = 2) -> str:
    return format_mean_std(values, digits) if values else missing


def table_rows(table: str, results: dict[str, dict[int, dict]], seeds: list[int], model: dict | None = None,
               missing: str = NOT_RUN) -> list[str]:
    """The markdown table of ``table`` (header, separator, one line per row): the paper's Full-8 mean errors, mean ±
    std over seeds of the four statistics, the seeds done and the constant-pose baseline's mean errors; a row
    without any seed reads ``missing`` in every cell of ours (its baseline ``-`` when ``missing`` is "not yet
    run", as the tables always had)."""
    lines = [
        "| row | variant | paper Full-8 (m / deg) | t mean (m) | t median (m) | r mean (deg) | r median (deg) "
        "| seeds | baseline t / r mean |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in TABLES[table]:
        runs = results.get(row.variant, {})
        done = [s for s in seeds if s in runs]
        cells = [_cell([float(runs[s]["mean"][stat]) for s in done], missing) for stat in STATS]
        base = (
            f"{format_mean_std([float(runs[s]['baseline']['t_mean']) for s in done])} / "
            f"{format_mean_std([float(runs[s]['baseline']['r_mean']) for s in done])}"
            if done else ("-" if missing == NOT_RUN else missing)
        )
        shared = canonical_variant(row.variant, model)
        name = f"`{row.variant}`" + (f" (run of `{shared}`)" if shared != row.variant else "")
        lines.append(
            f"| {row.label} | {name} | {row.paper_t:.2f} / {row.paper_r:.2f} | " + " | ".join(cells)
            + f" | {len(done)}/{len(seeds)} | {base} |"
        )
    return lines


def table_markdown(
    table: str, results: dict[str, dict[int, dict]], seeds: list[int], command: str, model: dict | None = None,
    missing: str = NOT_RUN,
) -> str:
    """The markdown of one table: per row the paper's Full-8 mean errors, then mean ± std over seeds of the four
    statistics on the simulated city's test runs, the seeds done, and the constant-pose baseline's mean errors.

    ``results[variant][seed]`` is that run's metrics.json content (rows without any finished seed read
    ``missing``: "not yet run", or "not recorded" for tables from records); ``model`` is the study's base model
    overrides (named in the text when there are any).
    """
    base_text = f" Base model: the tiny preset with {model}." if model else ""
    lines = [
        f"### {TABLE_TITLES[table]}",
        "",
        "Paper: Oxford Radar Full-8, mean errors (m / deg). Here: the simulated city (hypliloc simulate, default "
        "preset), tiny training preset, mean over the test runs; mean ± sample std over seeds. One row alone: the "
        "command below with `--variants NAME`." + base_text,
        "",
        f"Command: `{command}`",
        "",
        *table_rows(table, results, seeds, model, missing),
    ]
    return "\n".join(lines) + "\n"


def outlier_rows(runs: dict[int, dict], seeds: list[int], missing: str = NOT_RUN) -> list[str]:
    """The markdown table of the outlier filter (header, separator, one line per threshold) for the full model's
    ``runs``; without any seed every cell of ours reads ``missing``."""
    done = [s for s in seeds if s in runs]
    lines = [
        "| threshold (m) | paper t / r mean | paper remaining (%) | t mean (m) | r mean (deg) | remaining (%) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for thr, (pt, pr, prem) in PAPER_OUTLIER_FULL8.items():
        t_vals, r_vals, rem_vals, empty = [], [], [], 0
        for s in done:
            row = _outlier_row(runs[s], thr)
            if row["t_mean"] is None:  # every pose dropped at this threshold
                empty += 1
            else:
                t_vals.append(float(row["t_mean"]))
                r_vals.append(float(row["r_mean"]))
            rem_vals.append(100.0 * float(row["remaining"]))
        note = f" ({empty} seed(s): no pose left)" if empty else ""
        label = "none" if thr is None else f"{thr:g}"
        t_cell = format_mean_std(t_vals) if t_vals else ("no pose left" if done else missing)
        r_cell = format_mean_std(r_vals) if r_vals else ("no pose left" if done else missing)
        lines.append(
            f"| {label} | {pt:.2f} / {pr:.2f} | {prem:.1f} | {t_cell}{note} | {r_cell} | "
            f"{_cell(rem_vals, missing, 1)} |"
        )
    return lines


def outlier_markdown(runs: dict[int, dict], seeds: list[int], command: str, missing: str = NOT_RUN) -> str:
    """The supplement's outlier-filter table for the full model: per threshold the paper's Full-8 numbers beside
    mean ± std over seeds of the mean errors and the remaining share of the pooled test poses."""
    lines = [
        "### Supplement: performance after outlier filtering (full model)",
        "",
        "A prediction farther than the threshold from every training pose is dropped (hypliloc evaluate's "
        "`outlier_filter`). Paper: Full-8; here: both simulated test runs pooled, mean ± std over seeds.",
        "",
        f"Command: `{command}`",
        "",
        *outlier_rows(runs, seeds, missing),
    ]
    return "\n".join(lines) + "\n"


def _outlier_row(metrics: dict, threshold: float | None) -> dict:
    for row in metrics["outlier_filter"]["rows"]:
        thr = row["threshold"]
        if (thr is None and threshold is None) or (thr is not None and threshold is not None
                                                    and math.isclose(thr, threshold)):
            return row
    raise ValueError(f"metrics.json has no outlier-filter row for threshold {threshold!r}")


# ---------------------------------------------------------------------------------------------------------------
# the study


def run_study(
    out: str | Path = "runs/ablation",
    data: str | Path = "data/sim8",
    *,
    tables: list[str] | None = None,
    variants: list[str] | None = None,
    seeds: int = DEFAULT_SEEDS,
    epochs: int = DEFAULT_EPOCHS,
    device: str = "auto",
    sim_config=None,
    overrides: dict | None = None,
    model: dict | None = None,
    workers: int | None = None,
    dry_run: bool = False,
    progress: bool = False,
    record: str | Path | None = None,
    docs: str | Path | None = None,
    report_only: bool = False,
    root: str | Path | None = None,
) -> dict:
    """Run (or resume) the study and write its tables; returns the summary written to ``OUT/summary.json``.

    ``sim_config`` (a ``SimConfig``, default the default city with ``STUDY_CITY``'s runs and scan interval) and
    ``overrides`` (TrainConfig fields on top of each run's configuration, e.g. a small batch) exist for tests. ``model``: the study's base ``ModelConfig`` overrides
    (``--model``; see the module docstring). ``dry_run`` only lists what is to be done and the time estimate from the
    finished runs' timings.

    ``record``: the records' directory (``--record``; tables from the records, recorded runs skipped), ``docs``: a
    markdown file whose ``ablation-*`` markers get the tables (``--docs``, needs ``record``), ``report_only``:
    train nothing (``--report-only``), ``root``: what the records' paths are made relative to (default the
    current directory, the repository root).
    """
    from hypliloc.sim.simulator import simulate
    from hypliloc.prepare import prepare_data

    tables = list(TABLES) if tables is None else list(tables)
    selected = select_variants(tables, variants)
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds must be an int >= 1, got {seeds!r}")
    if docs is not None and record is None:
        raise ValueError("--docs writes the tables from the records: give --record too")
    seed_list = list(range(seeds))
    out = Path(out)
    record = None if record is None else Path(record)
    docs = None if docs is None else Path(docs)
    root = Path.cwd() if root is None else Path(root)
    model = check_base_model(model)

    def config_of(variant: str, seed: int) -> TrainConfig:
        return study_config(variant, seed, epochs, device, model, overrides)

    def report() -> dict:
        summary = write_reports(out, tables, seed_list, epochs, Path(data), model, record=record,
                                config_of=config_of, root=root)
        if docs is not None:
            write_docs(docs, tables, record, seeds=seeds, epochs=epochs, data=data, model=model,
                       overrides=overrides, root=root)
        return summary

    # one run per distinct network and seed; seed by seed, so a partial study has whole tables for the first seeds
    jobs: dict[tuple[str, int], TrainConfig] = {}
    for s in seed_list:
        for v in selected:
            jobs.setdefault((canonical_variant(v, model), s), config_of(canonical_variant(v, model), s))
    epochs_of = {key: cfg.epochs for key, cfg in jobs.items()}
    # every record and run directory is checked before anything trains: one of another configuration stops here
    recorded = set()
    if record is not None:
        recorded = {key for key, cfg in jobs.items() if record_state(record_dir(record, *key, model), cfg) == "done"}
    states = {key: "recorded" if key in recorded else run_state(run_dir(out, key[0], key[1], model), cfg)
              for key, cfg in jobs.items()}
    # finished in OUT but not yet recorded: recorded without training
    unrecorded = [key for key, st in states.items() if st == "done" and record is not None]
    todo = [key for key, st in states.items() if st not in ("done", "recorded")]
    timings_path = out / "timings.json"
    timings = json.loads(timings_path.read_text()) if timings_path.is_file() else {}
    if record is not None:
        timings = {**record_timings(record, seed_list, model), **timings}
    _log(f"{len(selected)} rows, {len(jobs)} distinct runs ({len(jobs) - len(todo)} done, {len(todo)} to do"
         + (f"; {len(recorded)} recorded, {len(unrecorded)} to record from {out}" if record is not None else "")
         + f"), {epochs} epochs each; estimate: {estimate_remaining(todo, epochs_of, timings, _cost_class)}")
    if dry_run:
        for key in unrecorded:
            _log(f"to record: {key[0]} seed {key[1]} (finished in {run_dir(out, *key, model)})")
        for key in todo:
            _log(f"to do: {key[0]} seed {key[1]} ({states[key]})")
        return {"todo": [list(k) for k in todo], "done": len(jobs) - len(todo),
                "unrecorded": [list(k) for k in unrecorded]}

    for key in unrecorded:
        _log(f"recording {key[0]} seed {key[1]} from {run_dir(out, *key, model)}")
        write_record(run_dir(out, *key, model), record_dir(record, *key, model), root,
                     timings.get(f"{key[0]}/seed{key[1]}"))
    if docs is not None:
        report()  # the markers checked, and the docs' tables what the records hold, before hours of training
    if report_only:
        if todo:
            _log(f"--report-only: {len(todo)} runs not trained")
        return report()

    if todo:
        _log(f"simulating the city into {data} (reused when complete)")
        if sim_config is None:
            from hypliloc.sim.simulator import SimConfig

            sim_config = dataclasses.replace(SimConfig.default(), **STUDY_CITY)
        simulate(Path(data), config=sim_config, workers=workers, progress=progress)
    caches: dict[str, Path] = {}
    for n, key in enumerate(todo, 1):
        cfg = jobs[key]
        setting = cfg.preprocess["projection"]
        if setting not in caches:
            _log(f"preprocessing ({setting}; reused when cached)")
            caches[setting] = Path(prepare_data("sim", str(data), cfg, cache=str(Path(data) / "hypliloc_cache"),
                                                progress=progress))
        directory = run_dir(out, *key, model)
        _log(f"[{n}/{len(todo)}] {key[0]} seed {key[1]}: {states[key]}")
        res = train_and_evaluate(cfg, caches[setting], directory, progress=progress)
        timing = {
            "train_s": res["train_s"], "eval_s": res["eval_s"], "epochs_trained": res["epochs_trained"],
            "uses_bev": uses_bev(key[0]), "uses_3d_only": _modalities(key[0]) == ("3d",),
        }
        timings[f"{key[0]}/seed{key[1]}"] = timing
        out.mkdir(parents=True, exist_ok=True)
        timings_path.write_text(json.dumps(timings, indent=2) + "\n")
        if record is not None:
            write_record(directory, record_dir(record, *key, model), root, timing)
        report()  # the tables so far, after every run
        m = res["metrics"]["mean"]
        _log(f"  {m['t_mean']:.2f} m / {m['r_mean']:.2f} deg (test mean) in {res['train_s']:.0f} s; remaining: "
             f"{estimate_remaining(todo[n:], epochs_of, timings, _cost_class)}")
    return report()


def _modalities(variant: str) -> tuple[str, ...]:
    return _tiny_model().variant(variant).modalities


def _cost_class(variant: str) -> str:
    """Runs of similar cost per epoch: with a BEV image, 3D branch only, or the rest."""
    return "bev" if uses_bev(variant) else ("3d" if _modalities(variant) == ("3d",) else "other")


def collect(out: Path, seeds: list[int], model: dict | None = None) -> dict[str, dict[int, dict]]:
    """``{variant: {seed: metrics.json}}`` for every row of every table with an evaluated run."""
    results: dict[str, dict[int, dict]] = {}
    for variant in VARIANT_ORDER:
        for s in seeds:
            path = run_dir(out, variant, s, model) / "eval" / "metrics.json"
            if path.is_file():
                results.setdefault(variant, {})[s] = json.loads(path.read_text())
    return results


def _shown(path: Path, root: Path | None) -> str:
    """``path`` as a command line shows it: relative to ``root`` when it lies under it, else as given."""
    path = Path(path)
    if root is not None and path.is_absolute():
        try:
            return str(path.relative_to(Path(root).resolve())) or "."
        except ValueError:
            pass
    return str(path)


def study_command(
    table: str,
    seeds: int,
    epochs: int,
    out: Path,
    data: Path,
    variants: list[str] | None = None,
    model: dict | None = None,
    record: Path | None = None,
    root: Path | None = None,
) -> str:
    """The command line that (re)produces ``table`` (or only ``variants`` of it) in ``out`` from the city ``data``
    on the base ``model`` overrides; with ``record`` the records' directory instead of ``out`` (the tables come
    from the records), it and ``data`` shown relative to ``root`` when they lie under it."""
    where = f"--out {out}" if record is None else f"--record {_shown(record, root)}"
    shown_data = data if record is None else _shown(data, root)
    text = (f"python -m examples.hypliloc.studies.ablation --tables {table} --seeds {seeds} --epochs {epochs} {where} "
            f"--data {shown_data}")
    if model:
        text += " --model " + " ".join(shlex.quote(f"{k}={v!r}") for k, v in model.items())
    return text + (" --variants " + " ".join(variants) if variants else "")


def write_reports(
    out: Path, tables: list[str], seeds: list[int], epochs: int, data: Path, model: dict | None = None, *,
    record: Path | None = None, config_of=None, root: Path | None = None,
) -> dict:
    """Write ``OUT/<table>.md`` for ``tables``, ``OUT/outlier.md`` (when the full model ran) and
    ``OUT/summary.json`` (every table, with the runs found in ``out``) of the study on the base ``model``.

    With ``record`` the runs are the records there instead (``config_of(run, seed)``: the ``TrainConfig`` each must
    have; a missing cell reads "not recorded", ``outlier.md`` is always written)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = check_base_model(model)
    if record is None:
        results, missing = collect(out, seeds, model), NOT_RUN
    else:
        if config_of is None:
            raise ValueError("write_reports: tables from records need config_of")
        results, missing = collect_records(record, seeds, config_of, model), NOT_RECORDED
    summary: dict = {"seeds": seeds, "epochs": epochs, "model": model, "commands": {}, "tables": {}}
    if record is not None:
        summary["source"] = {"records": _shown(record, root)}
    for t in TABLES:
        command = study_command(t, len(seeds), epochs, out, data, model=model, record=record, root=root)
        summary["commands"][t] = command
        if t in tables:
            (out / f"{t}.md").write_text(table_markdown(t, results, seeds, command, model, missing))
        summary["tables"][t] = {
            r.variant: {
                "label": r.label,
                "paper_full8": {"t_mean": r.paper_t, "r_mean": r.paper_r},
                "run": canonical_variant(r.variant, model),
                **({"simulated": aggregate(results[r.variant])} if r.variant in results else {}),
            }
            for r in TABLES[t]
        }
    if FULL_MODEL in results or record is not None:
        command = study_command("table3", len(seeds), epochs, out, data, [FULL_MODEL], model, record, root)
        summary["commands"]["outlier"] = command
        (out / "outlier.md").write_text(outlier_markdown(results.get(FULL_MODEL, {}), seeds, command, missing))
        summary["outlier"] = {
            str(s): metrics["outlier_filter"]["rows"] for s, metrics in sorted(results.get(FULL_MODEL, {}).items())
        }
    summary["runs"] = {v: {str(s): m["mean"] for s, m in r.items()} for v, r in results.items()}
    if record is not None:
        summary["timings"] = record_timings(record, seeds, model)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


# ---------------------------------------------------------------------------------------------------------------
# the tables in a docs file (``--docs FILE``) and the check that ties them to the records

#: the docs blocks: ``<!-- ablation-NAME:begin -->`` ... ``<!-- ablation-NAME:end -->``
DOC_BLOCKS = ("table3", "table4", "table5", "outlier")


def marker_name(block: str) -> str:
    return f"ablation-{block}"


def docs_blocks(
    record: Path, *, seeds: int = DEFAULT_SEEDS, epochs: int = DEFAULT_EPOCHS, data: str | Path = "data/sim8",
    model: dict | None = None, overrides: dict | None = None, root: str | Path | None = None,
    blocks: tuple[str, ...] = DOC_BLOCKS,
) -> dict[str, str]:
    """``{block: text}``: what the docs hold between each block's markers, from the records in ``record`` (checked
    against the study of ``seeds``, ``epochs``, ``model``, ``overrides``): the command that writes it and the
    table as the script's markdown file has it, a cell without a record "not recorded"."""
    model = check_base_model(model)
    seed_list = list(range(seeds))
    root = Path.cwd() if root is None else Path(root)

    def config_of(variant: str, seed: int) -> TrainConfig:
        return study_config(variant, seed, epochs, "auto", model, overrides)

    results = collect_records(Path(record), seed_list, config_of, model)
    base_text = f" Base model: the tiny preset with {model}." if model else ""
    texts = {}
    for block in blocks:
        if block == "outlier":
            command = study_command("table3", seeds, epochs, Path("."), Path(data), [FULL_MODEL], model, record, root)
            rows = outlier_rows(results.get(FULL_MODEL, {}), seed_list, NOT_RECORDED)
        elif block in TABLES:
            command = study_command(block, seeds, epochs, Path("."), Path(data), model=model, record=record, root=root)
            rows = table_rows(block, results, seed_list, model, NOT_RECORDED)
        else:
            raise ValueError(f"unknown docs block {block!r}; choose from {DOC_BLOCKS}")
        texts[block] = (f"Command: `{command}` (every number below from the records under "
                        f"`{_shown(record, root)}/`).{base_text}\n\n" + "\n".join(rows) + "\n")
    return texts


def write_docs(docs: Path, tables: list[str], record: Path, **study) -> None:
    """Write the blocks of ``tables`` and the outlier filter's (:func:`docs_blocks`) between their markers in
    ``docs`` (``benchmarks.doc_markers``: a ValueError naming the file and markers when a pair is missing)."""
    wanted = tuple(b for b in DOC_BLOCKS if b in tables or b == "outlier")
    for block, text in docs_blocks(record, blocks=wanted, **study).items():
        write_between_markers(Path(docs), marker_name(block), text)


def _between(text: str, name: str) -> str | None:
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        return None
    inner = text.split(begin, 1)[1].split(end, 1)[0]
    return inner[1:] if inner.startswith("\n") else inner


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def docs_mismatches(docs: str | Path, record: str | Path, **study) -> list[str]:
    """What in ``docs`` between the ``ablation-*`` markers is not what the records in ``record`` give (a docs
    test asserts ``== []``): a missing marker pair, a table cell (named by block, row and column: a number
    changed by hand, a number where the records have none, "not recorded" where they have one), or another line.

    ``study``: :func:`docs_blocks`'s keywords (``seeds``, ``epochs``, ``data``, ``model``, ``overrides``, ``root``,
    ``blocks``). Raises what :func:`record_state` raises for a record of another configuration.
    """
    docs = Path(docs)
    text = docs.read_text()
    problems = []
    for block, expected in docs_blocks(Path(record), **study).items():
        name = marker_name(block)
        actual = _between(text, name)
        if actual is None:
            problems.append(f"{docs}: no single <!-- {name}:begin --> ... <!-- {name}:end --> pair")
            continue
        want, have = expected.splitlines(), actual.splitlines()
        header = next((_cells(line) for line in want if line.startswith("|")), [])
        if len(want) != len(have):
            problems.append(f"{docs} {name}: {len(have)} lines, the records give {len(want)}")
        for w, h in zip(want, have):
            if w == h:
                continue
            if w.startswith("|") and h.startswith("|") and not set(w) <= set("|-: "):
                wc, hc = _cells(w), _cells(h)
                if len(wc) != len(hc):
                    problems.append(f"{docs} {name}: row {hc[0]!r} has {len(hc)} cells, the records give {len(wc)}")
                    continue
                for column, a, b in zip(header, wc, hc):
                    if a != b:
                        problems.append(f"{docs} {name}: row {wc[0]!r}, column {column!r}: the doc has {b!r}, "
                                        f"the records give {a!r}")
            else:
                problems.append(f"{docs} {name}: the doc has {h!r}, the records give {w!r}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tables", nargs="+", default=list(TABLES), choices=list(TABLES), help="tables to run")
    parser.add_argument("--variants", nargs="+", help="only these rows (ABLATIONS keys) of the chosen tables")
    parser.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, help=f"seeds 0..N-1 (default {DEFAULT_SEEDS})")
    parser.add_argument("--epochs", type=int, default=DEFAULT_EPOCHS, help=f"epochs per run (default {DEFAULT_EPOCHS})")
    parser.add_argument("--out", default="runs/ablation", help="output directory (default runs/ablation)")
    parser.add_argument("--data", default="data/sim8", help="simulated city directory (default data/sim8)")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="training device")
    parser.add_argument("--workers", type=int, help="simulator processes (default: all cores)")
    parser.add_argument("--model", nargs="+", default=[], metavar="KEY=VALUE",
                        help="ModelConfig overrides of the tiny preset under every row "
                             "(a study of another base network)")
    parser.add_argument("--record", metavar="DIR",
                        help="write each finished run's committed record to DIR/<run>/seed<k> (e.g. "
                             "docs/runs/ablation), skip the recorded runs, and compute the tables from the records")
    parser.add_argument("--docs", metavar="FILE",
                        help="write the tables from the records between FILE's <!-- ablation-table3:begin --> ... "
                             "markers (table4, table5, outlier too); needs --record")
    parser.add_argument("--report-only", action="store_true",
                        help="train nothing: record the finished runs of --out, write the tables (and --docs)")
    parser.add_argument("--dry-run", action="store_true", help="list the runs to do and the time estimate only")
    parser.add_argument("--progress", action="store_true", help="progress bars")
    args = parser.parse_args(argv)
    if args.docs and not args.record:
        parser.error("--docs writes the tables from the records: give --record DIR too")
    run_study(args.out, args.data, tables=args.tables, variants=args.variants, seeds=args.seeds, epochs=args.epochs,
              device=args.device, workers=args.workers, dry_run=args.dry_run, progress=args.progress,
              model=parse_key_values(args.model, "--model"), record=args.record, docs=args.docs,
              report_only=args.report_only)
    if not args.dry_run:
        for t in args.tables:
            print((Path(args.out) / f"{t}.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
