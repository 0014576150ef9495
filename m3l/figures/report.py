"""From a spec's results tree to the paper's tables, claims and figures.

    python -m m3l.report SPEC [--results-root results] [--figures-dir DIR] [--stage STAGE] [--figure NAME]

Stages (default ``all``, in this order):

* ``aggregate``: every run's ``eval.csv`` and ``train_log.csv`` ->
  ``results/<experiment>/summary.csv`` (mean +- s.e. over seeds of per-seed means, the paper's
  statistic), ``robust.csv`` (rliable IQM/mean with stratified-bootstrap CIs and probability of
  improvement), ``curves.csv`` (learning curves on a common step grid) and ``auc.csv`` (per-seed
  normalised area under the success curve) and ``look.csv`` (the look diagnostics of every
  evaluated checkpoint, from the runs' eval.json; their mean +- s.e. over seeds also joins
  summary.csv's rows). A spec with ``variants`` gets a ``variant`` column in
  each, so every variant has its own rows. A run without ``eval.csv`` is an error naming it
  (``--evaluated-only`` aggregates the runs evaluated so far and names the others), and
  so is a run whose stored config differs from the spec's (``stale (differs: FIELD)``, as
  ``m3l.run --dry-run`` says).
* ``claims``: ``results/<experiment>/claims.md``, the paper's section 6 claims checked with the
  rule of :mod:`m3l.tables.claims`; the frame-stack claim reads the frame-stack experiment's tables.
* ``figures``: PDFs under ``<figures dir>/<experiment>/`` (the figures dir is ``--figures-dir``,
  else the spec's ``report.figures_dir``, default ``figures``): ``learning_curves``,
  ``generalization``, ``baselines``, ``frame_stack``, ``mae_reconstruction``, ``look`` (does the
  policy look? over training) and those env figures
  of :mod:`m3l.figures.envs` that show one of the spec's tasks. One folder per experiment, so that
  no experiment's figure can overwrite another's or stand in for it as a Snakemake target.
  ``--figure NAME`` builds one (the Snakefile does this).

The spec's ``report:`` block (:class:`m3l.spec.schema.ReportConfig`) names the frame-stack
experiment's spec (``frame_stack_spec``, relative to the spec file) whose results feed
``frame_stack.pdf`` and claim (e); without one, the figure uses this spec's own runs (whatever k
they have).
Every plot is a function of the CSVs above, so figures can be restyled without rerunning anything.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from m3l.catalog import ENV_FIGURE_NAMES, RESULT_FIGURE_TABLES, RESULT_FIGURES
from m3l.files import DamagedFileError, command, validated_csv_text
from m3l.methods import RECONSTRUCTION, get_method
from m3l.runs.checkpoint import list_checkpoints
from m3l.runs.rundir import RunDir
from m3l.spec.load import add_spec_arguments, load_spec
from m3l.spec.schema import RunConfig, Spec, SpecError, format_run_id

if TYPE_CHECKING:
    import pandas as pd


class ReportError(RuntimeError):
    """Missing results; the message names the runs and files."""


def experiment_dir(spec: Spec, results_root: str | Path) -> Path:
    return Path(results_root) / spec.experiment


def frame_stack_spec_path(spec: Spec, spec_path: str | Path) -> Path | None:
    rel = spec.report.frame_stack_spec
    if rel is None:
        return None
    path = Path(spec_path).parent / rel
    if not path.is_file():
        raise ReportError(f"{spec_path}: report.frame_stack_spec {rel!r} -> {path} does not exist")
    return path


def mae_run(spec: Spec) -> RunConfig | None:
    """The run whose newest checkpoint draws Fig. 10, or None when the spec has no MAE run.

    A sweep's variant defaults to its first, not its last: the first is the one a spec lists as
    its baseline, and the last is the newest, so the one most likely to be still training when
    someone draws the figures of what is evaluated so far."""
    wanted = _mae_identity(spec)
    return next((r for r in spec.runs() if (r.task, r.method, r.variant, r.seed) == wanted), None)


def _mae_identity(spec: Spec) -> tuple[str, str, str | None, int]:
    """``report.mae``'s task, method, variant and seed, each defaulting to the spec's first."""
    mc = spec.report.mae
    return (mc.task or spec.tasks[0], mc.method, mc.variant if mc.variant is not None else spec.variant_list[0],
            mc.seed if mc.seed is not None else spec.seed_list[0])


# --- aggregate --------------------------------------------------------------------------------------

def refuse_stale_runs(spec: Spec, results_root: str | Path, runs: list[RunConfig] | None = None) -> None:
    """Tables built from a run trained with another config would report numbers of an experiment
    nobody asked for under this spec's name; the verdict is ``m3l.run --dry-run``'s."""
    from m3l.runs.state import run_state  # noqa: PLC0415 (the Snakefile imports this module; keep that cheap)

    stale = [(cfg, st) for cfg in (spec.runs() if runs is None else runs)
             if (st := run_state(cfg, cfg.run_dir(results_root), count_steps=False)).status == "stale"]
    if stale:
        raise ReportError(
            f"experiment {spec.experiment}: {len(stale)} run(s) bound to another config than the spec's: "
            + "; ".join(f"{cfg.run_id} ({cfg.run_dir(results_root)}): {st}" for cfg, st in stale[:10])
            + (" ..." if len(stale) > 10 else "")
            + ". Retrain them (python -m m3l.run SPEC --archive-stale), or use another experiment name "
              "or results root")


def _run_identity(cfg: RunConfig) -> dict:
    """What a run's files do not say about it: its variant (none for a variant-free spec, whose
    tables therefore have no ``variant`` column)."""
    return {"variant": cfg.variant} if cfg.variant is not None else {}


def evaluated_runs(spec: Spec, results_root: str | Path) -> tuple[list[RunConfig], list[RunConfig]]:
    """The spec's runs with an eval.csv, and those without."""
    done, left = [], []
    for cfg in spec.runs():
        (done if RunDir(cfg.run_dir(results_root)).eval_csv.is_file() else left).append(cfg)
    return done, left


def _eval_files(runs: list[RunConfig], spec: Spec, results_root: str | Path) -> dict[Path, dict]:
    files, missing = {}, []
    for cfg in runs:
        path = RunDir(cfg.run_dir(results_root)).eval_csv
        if path.is_file():
            files[path] = _run_identity(cfg)
        else:
            missing.append(cfg.run_id)
    if missing:
        raise ReportError(f"experiment {spec.experiment}: {len(missing)} run(s) not evaluated "
                          f"(no eval.csv): {', '.join(map(str, missing[:10]))}"
                          f"{' ...' if len(missing) > 10 else ''}; run python -m m3l.run SPEC --stage eval")
    return files


def _look_files(runs: list[RunConfig], results_root: str | Path) -> dict[Path, dict]:
    """Each run's eval.json (written with its eval.csv, which _eval_files requires) with what the
    file does not say: frame stack and variant, the keys summary.csv's rows carry."""
    return {RunDir(cfg.run_dir(results_root)).eval_json: {"frame_stack": cfg.train.frame_stack,
                                                          **_run_identity(cfg)}
            for cfg in runs}


def _train_log_identities(runs: list[RunConfig], spec: Spec, results_root: str | Path) -> dict[Path, dict]:
    out, missing = {}, []
    for cfg in runs:
        log = RunDir(cfg.run_dir(results_root)).train_log
        if log.is_file():
            out[log] = {"task": cfg.task, "method": cfg.method, "seed": cfg.seed,
                        "frame_stack": cfg.train.frame_stack, **_run_identity(cfg)}
        else:
            missing.append(cfg.run_id)
    if missing:
        raise ReportError(f"experiment {spec.experiment}: no train_log.csv for {', '.join(missing[:10])}")
    return out


def aggregate(spec: Spec, results_root: str | Path = "results", evaluated_only: bool = False) -> dict[str, Path]:
    """Write summary/robust/curves/auc CSVs of ``spec`` under results/<experiment>/.

    ``evaluated_only``: the tables of the runs evaluated so far, for a look at an experiment whose
    other runs still train; the runs left out are named on stderr, and the claims computed on
    such tables count only the seeds they hold."""
    from m3l.tables import aggregate as ag  # noqa: PLC0415
    from m3l.tables import curves, look, robust  # noqa: PLC0415

    refuse_stale_runs(spec, results_root)
    rc, out_dir = spec.report, experiment_dir(spec, results_root)
    runs, left_out = evaluated_runs(spec, results_root) if evaluated_only else (spec.runs(), [])
    if evaluated_only:
        if not runs:
            raise ReportError(f"experiment {spec.experiment}: no run is evaluated yet; run python -m m3l.run SPEC --stage eval")
        if left_out:
            print(f"{spec.experiment}: {len(runs)} of {len(runs) + len(left_out)} runs evaluated; not in the tables: "
                  + ", ".join(cfg.run_id for cfg in left_out), file=sys.stderr)
    evals = ag.load_eval(_eval_files(runs, spec, results_root))
    logs = ag.load_train_logs(_train_log_identities(runs, spec, results_root))
    looks = look.load_looks(_look_files(runs, results_root))
    paths = {
        "summary.csv": ag.write_summary(look.with_looks(ag.summarize(evals), looks), spec.experiment,
                                        results_root),
        "robust.csv": robust.write_robust(robust.robust_stats(evals, reps=rc.bootstrap_reps),
                                          spec.experiment, results_root),
        "curves.csv": ag.write_csv(curves.learning_curves(logs, rc.curve_bins), out_dir / "curves.csv"),
        "auc.csv": ag.write_csv(curves.area_under_curve(logs), out_dir / "auc.csv"),
        "look.csv": ag.write_csv(looks, out_dir / "look.csv"),
    }
    return paths


def _read(path: Path) -> pd.DataFrame:
    import pandas as pd  # noqa: PLC0415 (the Snakefile imports this module; keep that cheap)

    if not path.is_file():
        raise ReportError(f"{path} does not exist; run python -m m3l.report SPEC --stage aggregate first")
    try:
        text = validated_csv_text(path, {}, append_only=False,
                                  fix="rerun python -m m3l.report SPEC --stage aggregate: it rewrites the tables")
    except DamagedFileError as err:
        raise ReportError(str(err)) from None
    df = pd.read_csv(io.StringIO(text), dtype={"variant": str})  # a variant named 007 stays 007
    if "frame_stack" in df:
        df["frame_stack"] = df["frame_stack"].astype("Int64")
    return df


def claims(spec: Spec, spec_path: str | Path, results_root: str | Path = "results") -> Path:
    from m3l.tables.claims import check_claims, write_claims_md  # noqa: PLC0415

    base = experiment_dir(spec, results_root)
    fs_summary = fs_auc = None
    fs_path = frame_stack_spec_path(spec, spec_path)
    if fs_path is not None:

        fs_dir = experiment_dir(load_spec(fs_path), results_root)
        fs_summary, fs_auc = _read(fs_dir / "summary.csv"), _read(fs_dir / "auc.csv")
    found = check_claims(_read(base / "summary.csv"), _read(base / "robust.csv"), _read(base / "auc.csv"),
                         frame_stack_auc=fs_auc, frame_stack_summary=fs_summary)
    return write_claims_md(found, base / "claims.md")


# --- figures ----------------------------------------------------------------------------------------

def figures_dir(spec: Spec, override: str | Path | None = None) -> Path:
    """``<override or report.figures_dir>/<experiment>``: the figures dir is a parent shared by
    experiments, and each writes only into its own folder."""
    parent = Path(override) if override is not None else Path(spec.report.figures_dir)
    return parent / spec.experiment


def figure_names(spec: Spec) -> list[str]:
    from m3l.figures.envs import env_figures_for  # noqa: PLC0415

    return [*RESULT_FIGURES, *env_figures_for(spec.tasks, spec.report.env_figures)]


def _figure_table(name: str, base: Path) -> pd.DataFrame:
    """The table figure ``name`` is drawn from: the catalog's, which the Snakefile declares too."""
    (table,) = RESULT_FIGURE_TABLES[name]
    return _read(base / table)


def make_figure(name: str, spec: Spec, spec_path: str | Path, results_root: str | Path = "results",
                out_dir: str | Path | None = None) -> Path:
    """Build one figure of the spec into the figures directory; returns the PDF's path."""
    from m3l.figures import results as rf  # noqa: PLC0415

    rc, out = spec.report, figures_dir(spec, out_dir)
    base = experiment_dir(spec, results_root)
    curve_metric = "success_rate" if rc.metric == "success" else "ep_return_mean"
    if name == "learning_curves":
        fig = rf.plot_learning_curves(_figure_table(name, base))
        rf.save_png(fig, out / f"{name}.png")  # the one figure users open first: also a PNG
    elif name == "generalization":
        fig = rf.plot_generalization(_figure_table(name, base), metric=rc.metric)
    elif name == "baselines":
        fig = rf.plot_baselines(_figure_table(name, base), metric=curve_metric)
    elif name == "frame_stack":
        fs_path = frame_stack_spec_path(spec, spec_path)
        if fs_path is not None:

            fs_spec = load_spec(fs_path)
            base, task, method = experiment_dir(fs_spec, results_root), fs_spec.tasks[0], fs_spec.methods[0]
        else:
            task = "insertion" if "insertion" in spec.tasks else spec.tasks[0]
            method = "m3l" if "m3l" in spec.methods else spec.methods[0]
        fig = rf.plot_frame_stack(_figure_table(name, base), task=task, method=method, metric=curve_metric)
    elif name == "look":
        from m3l.figures.look import plot_look  # noqa: PLC0415

        fig = plot_look(_figure_table(name, base))
    elif name == "mae_reconstruction":
        return _mae_figure(spec, results_root, out)
    elif name in ENV_FIGURE_NAMES:
        from m3l.figures.envs import make_env_figure  # noqa: PLC0415

        return make_env_figure(name, out, rc.env_pad_resolution, tasks=spec.tasks)
    else:
        raise ReportError(f"unknown figure {name!r}; choose from {figure_names(spec)}")
    return rf.save_pdf(fig, out / f"{name}.pdf")


def _mae_figure(spec: Spec, results_root: str | Path, out: Path) -> Path:
    from m3l.figures.mae import mae_reconstruction  # noqa: PLC0415

    cfg = mae_run(spec)
    if cfg is None:
        task, method, variant, seed = _mae_identity(spec)
        raise ReportError(f"report.mae: no run {format_run_id(task, method, seed, variant)} in this spec")
    if get_method(cfg.method).objective != RECONSTRUCTION:  # a plugin's objective reconstructs nothing
        raise ReportError(f"report.mae.method: {cfg.method!r} trains another objective than the MAE's, so there "
                          "is no reconstruction to draw: name a method that reconstructs (e.g. m3l), or leave "
                          "mae_reconstruction out of the figures you ask for")
    refuse_stale_runs(spec, results_root, [cfg])
    found = list_checkpoints(cfg.run_dir(results_root))
    if not found:
        raise ReportError(f"run {cfg.run_id}: no checkpoints in {RunDir(cfg.run_dir(results_root)).checkpoints}")
    return mae_reconstruction(found[-1], out / "mae_reconstruction.pdf", spec.report.mae.samples)


# --- CLI --------------------------------------------------------------------------------------------

def report(spec_path: str | Path, results_root: str | Path = "results", out_dir: str | Path | None = None,
           stages: tuple[str, ...] = ("aggregate", "claims", "figures"),
           only: list[str] | None = None, overrides: list[str] | None = None,
           evaluated_only: bool = False) -> list[Path]:

    spec = load_spec(spec_path, overrides)
    written: list[Path] = []
    if "aggregate" in stages:
        written += aggregate(spec, results_root, evaluated_only).values()
        fs_path = frame_stack_spec_path(spec, spec_path)
        # A full report also aggregates the frame-stack experiment; ``--stage aggregate`` (one
        # Snakemake job per experiment) writes only this spec's tables.
        if fs_path is not None and "claims" in stages and not only:
            written += aggregate(load_spec(fs_path), results_root).values()
    if "claims" in stages:
        written.append(claims(spec, spec_path, results_root))
    if "figures" in stages:
        for name in only or figure_names(spec):
            written.append(make_figure(name, spec, spec_path, results_root, out_dir))
    return written


def _main(argv: list[str] | None) -> int:

    parser = argparse.ArgumentParser(prog="python -m m3l.report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_spec_arguments(parser)
    parser.add_argument("--results-root", type=Path, default=Path("results"),
                        help="where run directories live (default: results)")
    parser.add_argument("--figures-dir", type=Path, default=None, help="parent of the experiment's figure folder "
                        "(figures land in DIR/<experiment>/); default: the spec's report.figures_dir")
    parser.add_argument("--stage", choices=("all", "aggregate", "claims", "figures"), default="all",
                        help="aggregate: the tidy tables; claims: the paper's claims checked on them; figures: "
                             "every figure; all (default): the three in that order")
    parser.add_argument("--figure", action="append", metavar="NAME", choices=[*RESULT_FIGURES, *ENV_FIGURE_NAMES],
                        help="only these figures (repeatable); one of: " + ", ".join([*RESULT_FIGURES, *ENV_FIGURE_NAMES]))
    parser.add_argument("--evaluated-only", action="store_true",
                        help="aggregate the runs evaluated so far and name the others (an interim look "
                             "at an experiment still training); default: every run of the spec, or an error")
    args = parser.parse_intermixed_args(argv)
    stages = ("aggregate", "claims", "figures") if args.stage == "all" else (args.stage,)
    try:
        if not args.spec.is_file():
            raise SpecError(f"spec file {args.spec} does not exist")
        for path in report(args.spec, args.results_root, args.figures_dir, stages, args.figure, args.overrides,
                           args.evaluated_only):
            print(path)
    except (SpecError, ReportError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


# The command: a damaged file or a refused write ends it with one line (m3l.files.command).
main = command(_main)


if __name__ == "__main__":
    sys.exit(main())
