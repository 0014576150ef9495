"""The report step on a small real run tree: summary, robust stats, claims and figures."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from m3l.catalog import RESULT_FIGURES, TABLES
from m3l.figures import report as rp
from m3l.run import main as run_main
from m3l.spec.load import load_spec

TINY_TRAIN = dict(n_envs=2, rollout=32, batch_size=16, n_epochs=1, total_steps=64, checkpoint_every=32,
                  torch_threads=1)


def is_pdf(path) -> bool:
    data = path.read_bytes()
    return data.startswith(b"%PDF-") and b"%%EOF" in data[-64:]


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """fake task x (m3l, vision_only) x 2 seeds, plus a frame-stack spec (k1, k4) x 2 seeds and
    a ladder-like spec (two variants that differ only in an env kwarg) x 1 seed on top of it
    through ``include``; trained and evaluated for real (tiny model, fake physics)."""
    from conftest import TINY_MODEL  # noqa: PLC0415

    tmp = tmp_path_factory.mktemp("report")
    base = dict(experiment="rep", tasks=["fake"], methods=["m3l", "vision_only"], seeds=[0, 1],
                train=TINY_TRAIN, model=dict(TINY_MODEL), env=dict(vec_env="dummy", max_episode_steps=12),
                eval=dict(checkpoints=2, episodes=2),
                report=dict(frame_stack_spec="fs.yaml", env_figures=[], bootstrap_reps=50, curve_bins=5,
                            mae=dict(samples=2)))
    (tmp / "main.yaml").write_text(yaml.safe_dump(base))
    (tmp / "fs.yaml").write_text(yaml.safe_dump(dict(
        include="main.yaml", experiment="rep_fs", methods=["m3l"],
        variants={"k1": {"train": {"frame_stack": 1}}, "k4": {"train": {"frame_stack": 4}}},
        report=dict(frame_stack_spec=None))))
    (tmp / "kw.yaml").write_text(yaml.safe_dump(dict(
        include="main.yaml", experiment="rep_kw", methods=["m3l"], seeds=[0],
        variants={"low": {"env": {"kwargs": {"pad_resolution": 8}}},
                  "high": {"env": {"kwargs": {"pad_resolution": 32}}}},
        report=dict(frame_stack_spec=None))))
    root = tmp / "results"
    for name in ("main.yaml", "fs.yaml", "kw.yaml"):
        assert run_main([str(tmp / name), "--stage", "all", "--results-root", str(root), "--no-progress"]) == 0
    return tmp, root


def test_frame_stack_spec_includes_the_base(tree):
    tmp, _ = tree
    fs = load_spec(tmp / "fs.yaml")
    assert fs.experiment == "rep_fs" and fs.methods == ["m3l"] and fs.eval.episodes == 2
    assert fs.report.frame_stack_spec is None and fs.report.bootstrap_reps == 50
    assert [r.run_id for r in fs.runs()] == ["fake/m3l/k1/seed0", "fake/m3l/k1/seed1",
                                             "fake/m3l/k4/seed0", "fake/m3l/k4/seed1"]
    assert [r.train.frame_stack for r in fs.runs()] == [1, 1, 4, 4]


def test_report_writes_summary_robust_claims_and_figures(tree):
    tmp, root = tree
    figs = tmp / "figs"
    assert rp.main([str(tmp / "main.yaml"), "--results-root", str(root), "--figures-dir", str(figs)]) == 0

    summary = pd.read_csv(root / "rep" / "summary.csv")
    assert len(summary) == 4  # fake x 2 methods x 2 conditions
    assert set(zip(summary["method"], summary["condition"])) == {
        (m, c) for m in ("m3l", "vision_only") for c in ("test", "train")}
    assert (summary["n_seeds"] == 2).all() and (summary["n_checkpoints"] == 2).all()
    assert (summary["n_episodes"] == 2 * 2 * 2).all()
    assert summary["success_se"].notna().all()  # 2 seeds: a real standard error

    look = pd.read_csv(root / "rep" / "look.csv")  # every run x checkpoint x condition, from eval.json
    assert len(look) == 2 * 2 * 2 * 2 and (look["feature_spread"] > 0).all() and (look["states"] > 0).all()
    assert summary["action_spread_mean"].notna().all() and summary["open_loop_seeds"].between(0, 2).all()

    robust = pd.read_csv(root / "rep" / "robust.csv")
    assert {"iqm", "mean", "poi"} <= set(robust["statistic"])
    assert (robust["reps"] == 50).all()
    poi = robust[robust["statistic"] == "poi"]
    assert set(zip(poi["method"], poi["baseline"])) == {("m3l", "vision_only")}

    fs_summary = pd.read_csv(root / "rep_fs" / "summary.csv")
    assert sorted(fs_summary["frame_stack"].unique()) == [1, 4]
    curves = pd.read_csv(root / "rep_fs" / "curves.csv")
    assert sorted(curves["frame_stack"].unique()) == [1, 4]

    claims = (root / "rep" / "claims.md").read_text()
    assert claims.startswith("# Claims") and "| a |" in claims and "| e |" in claims
    for table in TABLES:  # a variant-free spec's tables are what they were before variants
        assert "variant" not in pd.read_csv(root / "rep" / table).columns, table
    for name in RESULT_FIGURES:
        assert is_pdf(figs / "rep" / f"{name}.pdf"), name  # <figures dir>/<experiment>/
    assert not list(figs.glob("*.pdf"))


def test_variants_differing_only_in_env_kwargs_are_reported_apart(tree):
    """Same task, method, seed and frame stack: only the variant tells the runs apart, and each
    gets its own rows in every table, with its own run's numbers."""
    tmp, root = tree
    figs = tmp / "kw_figs"
    assert rp.main([str(tmp / "kw.yaml"), "--results-root", str(root), "--figures-dir", str(figs)]) == 0

    summary = pd.read_csv(root / "rep_kw" / "summary.csv")
    assert summary[["variant", "condition"]].values.tolist() == [
        ["high", "train"], ["high", "test"], ["low", "train"], ["low", "test"]]
    for variant in ("high", "low"):
        own = pd.read_csv(root / "rep_kw" / "fake" / "m3l" / variant / "seed0" / "eval.csv")
        for condition, rows in own.groupby("condition"):
            row = summary[(summary["variant"] == variant) & (summary["condition"] == condition)].iloc[0]
            assert row["n_episodes"] == len(rows) == 2 * 2
            assert row["return_mean"] == pytest.approx(rows["return"].mean())
            assert row["length_mean"] == pytest.approx(rows["length"].mean())
    for table in ("robust.csv", "curves.csv", "auc.csv"):
        assert set(pd.read_csv(root / "rep_kw" / table)["variant"]) == {"high", "low"}, table
    auc = pd.read_csv(root / "rep_kw" / "auc.csv")
    assert len(auc) == 2 and list(auc["seed"]) == [0, 0]
    assert "| a[high] |" in (root / "rep_kw" / "claims.md").read_text()
    for name in RESULT_FIGURES:
        assert is_pdf(figs / "rep_kw" / f"{name}.pdf"), name


def test_report_names_runs_without_evaluation(tree, capsys):
    tmp, root = tree
    spec = yaml.safe_load((tmp / "main.yaml").read_text())
    spec["seeds"] = [0, 1, 5]
    (tmp / "more.yaml").write_text(yaml.safe_dump(spec))
    assert rp.main([str(tmp / "more.yaml"), "--results-root", str(root), "--stage", "aggregate"]) == 2
    err = capsys.readouterr().err
    assert "fake/m3l/seed5" in err and "fake/vision_only/seed5" in err and "no eval.csv" in err
    assert rp.main([str(tmp / "missing.yaml")]) == 2
    assert "missing.yaml does not exist" in capsys.readouterr().err


def test_evaluated_only_aggregates_what_is_evaluated_and_names_the_rest(tree, tmp_path, capsys):
    """An interim look at an experiment still training: the evaluated runs' tables, the others
    named, claims on the seeds there are; nothing evaluated is still an error."""
    import shutil  # noqa: PLC0415

    tmp, root = tree
    partial = tmp_path / "results"
    shutil.copytree(root / "rep", partial / "rep")
    (partial / "rep" / "fake" / "vision_only" / "seed1" / "eval.csv").unlink()
    for name in ("summary.csv", "claims.md"):
        (partial / "rep" / name).unlink(missing_ok=True)  # from another test, if it ran first
    assert rp.main([str(tmp / "main.yaml"), "--results-root", str(partial), "--stage", "aggregate"]) == 2
    assert "fake/vision_only/seed1" in capsys.readouterr().err
    assert rp.main([str(tmp / "main.yaml"), "--results-root", str(partial), "--stage", "aggregate",
                    "--evaluated-only"]) == 0
    assert "3 of 4 runs evaluated; not in the tables: fake/vision_only/seed1" in capsys.readouterr().err
    summary = pd.read_csv(partial / "rep" / "summary.csv")
    assert dict(zip(summary["method"], summary["n_seeds"])) == {"m3l": 2, "vision_only": 1}
    assert set(pd.read_csv(partial / "rep" / "curves.csv")["method"]) == {"m3l", "vision_only"}
    shutil.copytree(root / "rep_fs", partial / "rep_fs")  # the claims read the frame-stack tables too
    assert rp.main([str(tmp / "fs.yaml"), "--results-root", str(partial), "--stage", "aggregate"]) == 0
    assert rp.main([str(tmp / "main.yaml"), "--results-root", str(partial), "--stage", "claims"]) == 0
    assert "fewer than 2 seeds" in (partial / "rep" / "claims.md").read_text()
    for seed in (0, 1):
        (partial / "rep" / "fake" / "m3l" / f"seed{seed}" / "eval.csv").unlink()
    (partial / "rep" / "fake" / "vision_only" / "seed0" / "eval.csv").unlink()
    assert rp.main([str(tmp / "main.yaml"), "--results-root", str(partial), "--stage", "aggregate",
                    "--evaluated-only"]) == 2
    assert "no run is evaluated yet" in capsys.readouterr().err


def test_mae_figure_draws_a_sweeps_first_variant_unless_told(tree, tmp_path):
    """While a sweep's newest variant still trains (no checkpoint yet), the MAE figure of what is
    evaluated so far draws from the first variant; ``report.mae.variant`` picks another, and a
    variant the spec lacks is refused at load, by its field."""
    import shutil  # noqa: PLC0415

    from m3l.runs.rundir import RunDir  # noqa: PLC0415
    from m3l.spec.schema import SpecError  # noqa: PLC0415

    tmp, root = tree
    partial = tmp_path / "results"
    shutil.copytree(root / "rep_kw", partial / "rep_kw")
    spec = load_spec(tmp / "kw.yaml")
    first, last = spec.variant_list  # in the file's order (the fixture's yaml.safe_dump sorts them)
    shutil.rmtree(RunDir(partial / "rep_kw" / "fake" / "m3l" / last / "seed0").checkpoints)
    assert rp.mae_run(spec).variant == first
    assert rp.main([str(tmp / "kw.yaml"), "--results-root", str(partial), "--figures-dir", str(tmp_path / "figs"),
                    "--stage", "figures", "--figure", "mae_reconstruction"]) == 0
    assert is_pdf(tmp_path / "figs" / "rep_kw" / "mae_reconstruction.pdf")
    told = load_spec(tmp / "kw.yaml", [f"report.mae.variant={last}"])
    assert rp.mae_run(told).run_id == f"fake/m3l/{last}/seed0"
    with pytest.raises(rp.ReportError, match="no checkpoints"):
        rp.make_figure("mae_reconstruction", told, tmp / "kw.yaml", partial, tmp_path / "figs")
    with pytest.raises(SpecError, match=r"report\.mae\.variant: unknown variant 'mid'"):
        load_spec(tmp / "kw.yaml", ["report.mae.variant=mid"])
    with pytest.raises(SpecError, match="no variants"):
        load_spec(tmp / "main.yaml", ["report.mae.variant=low"])
    absent = load_spec(tmp / "kw.yaml", [f"report.mae.variant={last}", "report.mae.seed=7"])
    with pytest.raises(rp.ReportError, match=f"report.mae: no run fake/m3l/{last}/seed7 in this spec"):
        rp.make_figure("mae_reconstruction", absent, tmp / "kw.yaml", partial, tmp_path / "figs")


def test_figures_are_functions_of_the_tables(tree, tmp_path):
    """Restyling needs only the CSVs: a figure rebuilt from them alone is a valid PDF."""
    tmp, root = tree
    from m3l.figures.results import plot_generalization, save_pdf  # noqa: PLC0415

    summary = pd.read_csv(root / "rep" / "summary.csv")
    out = save_pdf(plot_generalization(summary, condition="train"), tmp_path / "restyled.pdf")
    assert is_pdf(out)


def test_each_experiment_draws_into_its_own_folder(tree):
    """The frame-stack experiment's figures can neither overwrite the main one's nor stand in for
    them: each lands under <figures dir>/<experiment>/, also by the spec's report.figures_dir."""
    tmp, root = tree
    figs = tmp / "own"
    assert rp.main([str(tmp / "main.yaml"), "--results-root", str(root), "--figures-dir", str(figs),
                    "--stage", "figures", "--figure", "baselines"]) == 0
    main_pdf = (figs / "rep" / "baselines.pdf").read_bytes()
    assert rp.main([str(tmp / "fs.yaml"), "--results-root", str(root), "--figures-dir", str(figs),
                    "--stage", "figures", "--figure", "baselines"]) == 0
    assert (figs / "rep" / "baselines.pdf").read_bytes() == main_pdf
    assert is_pdf(figs / "rep_fs" / "baselines.pdf")
    spec = yaml.safe_load((tmp / "main.yaml").read_text())
    spec["report"]["figures_dir"] = str(tmp / "by_spec")
    (tmp / "by_spec.yaml").write_text(yaml.safe_dump(spec))
    assert rp.figures_dir(load_spec(tmp / "by_spec.yaml")) == tmp / "by_spec" / "rep"


def test_env_figures_show_only_the_specs_tasks(tmp_path, monkeypatch):
    from m3l.figures import envs  # noqa: PLC0415

    spec_file = tmp_path / "ins.yaml"
    spec_file.write_text(yaml.safe_dump(dict(experiment="ins", tasks=["insertion"], methods=["m3l"], seeds=[0])))
    spec = load_spec(spec_file)
    names = rp.figure_names(spec)
    assert "inhand_tactile" not in names  # the hand's figure
    assert {"envs", "observations", "objects", "generalization_examples"} <= set(names)
    drawn = []

    def pair(task, size, pad_resolution):
        drawn.append(task)
        return np.zeros((4, 4, 3)), np.zeros((4, 4, 3)), "done"

    monkeypatch.setattr(envs, "task_pair", pair)
    out = rp.make_figure("envs", spec, spec_file, tmp_path / "results", tmp_path / "figs")
    assert drawn == ["insertion"] and out == tmp_path / "figs" / "ins" / "envs.pdf" and is_pdf(out)
