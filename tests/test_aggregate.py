"""Statistics of m3l.tables (aggregate, robust, curves) on synthetic data whose answers are worked
out by hand."""

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from m3l.tables import aggregate as ag
from m3l.tables import curves as cv
from m3l.tables import robust as rb


def episodes(task="insertion", method="m3l", seed=0, checkpoints=4, n_episodes=25,
             successes_per_checkpoint=25, ret=1.0, condition="test", **extra):
    """Rows of one seed: ``checkpoints`` x ``n_episodes``, the first k of each succeed."""
    rows = [dict(task=task, method=method, seed=seed, checkpoint_step=(27 + c) * 100_000,
                 condition=condition, episode=e, success=e < successes_per_checkpoint,
                 length=100, **{"return": ret}, **extra)
            for c in range(checkpoints) for e in range(n_episodes)]
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- summarize


def test_summary_averages_each_seed_first_then_seeds():
    # seed 0: 4x25 all succeed; seed 1 lost half its checkpoints and never succeeds;
    # seed 2: 10 of 25 per checkpoint. Per-seed means 1, 0, 0.4; returns 10, 0, 5.
    df = pd.concat([episodes(seed=0, successes_per_checkpoint=25, ret=10.0),
                    episodes(seed=1, checkpoints=2, successes_per_checkpoint=0, ret=0.0),
                    episodes(seed=2, successes_per_checkpoint=10, ret=5.0)])
    flat_mean = df["success"].mean()  # 140 / 250, what a single groupby-mean would report
    row = ag.summarize(df).iloc[0]

    assert flat_mean == pytest.approx(0.56)
    assert row["success_mean"] == pytest.approx(1.4 / 3)
    assert row["success_se"] == pytest.approx(np.std([1, 0, 0.4], ddof=1) / math.sqrt(3))
    assert row["success_se"] == pytest.approx(0.29059, abs=1e-5)
    assert row["return_mean"] == pytest.approx(5.0)  # flat would be 6.0
    assert row["return_se"] == pytest.approx(5.0 / math.sqrt(3))
    assert (row["n_seeds"], row["n_checkpoints"], row["n_episodes"]) == (3, 2, 250)


def test_seed_mean_pools_its_checkpoints_and_episodes():
    # Checkpoints with 5, 10, 15, 20 successes of 25: seed mean 50/100.
    df = pd.concat([episodes(checkpoints=1, successes_per_checkpoint=k).assign(
        checkpoint_step=k) for k in (5, 10, 15, 20)])
    scores = ag.seed_scores(df)
    assert len(scores) == 1
    assert scores["success"].iloc[0] == pytest.approx(0.5)
    assert scores["n_checkpoints"].iloc[0] == 4


def test_one_seed_gives_nan_standard_error_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        row = ag.summarize(episodes(successes_per_checkpoint=5)).iloc[0]
    assert row["n_seeds"] == 1
    assert row["success_mean"] == pytest.approx(0.2)
    assert math.isnan(row["success_se"])


def test_summary_keeps_conditions_frame_stack_and_paper_order_apart():
    df = pd.concat([episodes(method=m, seed=s, condition=c, frame_stack=k,
                             successes_per_checkpoint=s)
                    for m in ("end_to_end", "m3l") for s in (0, 1) for c in ("test", "train")
                    for k in (1, 4)])
    out = ag.summarize(df)
    assert len(out) == 2 * 2 * 2
    assert list(out.columns[:4]) == ["task", "method", "condition", "frame_stack"]
    assert out["method"].iloc[0] == "m3l"  # paper order, not alphabetical
    assert out["condition"].iloc[0] == "train"
    assert out["success_mean"].tolist() == pytest.approx([0.5 / 25] * 8)


def test_write_summary_goes_to_results_experiment(tmp_path):
    summary = ag.summarize(pd.concat([episodes(seed=s) for s in range(2)]))
    path = ag.write_summary(summary, "generalization", tmp_path)
    assert path == tmp_path / "generalization" / "summary.csv"
    back = pd.read_csv(path)
    assert back["success_mean"].iloc[0] == 1.0 and back["n_seeds"].iloc[0] == 2
    assert [p.name for p in path.parent.iterdir()] == ["summary.csv"]  # no temp left


# --------------------------------------------------------------------------- load_eval


def write_csv(df, path):
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(path, index=False)
    return path


def test_load_eval_concatenates_files_and_types_columns(tmp_path):
    a = write_csv(episodes(seed=0, frame_stack=1), tmp_path / "a" / "eval.csv")
    write_csv(episodes(seed=1), tmp_path / "b" / "eval.csv")
    df = ag.load_eval([a, tmp_path / "b"])  # a directory stands for its eval.csv
    assert len(df) == 200
    assert df["success"].dtype == bool and df["seed"].dtype == "int64"
    assert df["frame_stack"].isna().sum() == 100  # not guessed for the file without it
    assert ag.summarize(df)["n_seeds"].tolist() == [1, 1]


def test_load_eval_reads_success_written_as_integers(tmp_path):
    path = write_csv(episodes(successes_per_checkpoint=5).astype({"success": int}),
                     tmp_path / "eval.csv")
    assert ag.load_eval([path])["success"].sum() == 20


def test_missing_column_names_the_file_and_the_column(tmp_path):
    write_csv(episodes(), tmp_path / "ok" / "eval.csv")
    bad = write_csv(episodes().drop(columns=["checkpoint_step"]), tmp_path / "bad" / "eval.csv")
    with pytest.raises(ValueError, match=r"bad/eval\.csv.*'checkpoint_step'"):
        ag.load_eval([tmp_path / "ok", bad])


def test_load_eval_rejects_missing_files_duplicates_and_bad_conditions(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        ag.load_eval([tmp_path / "nowhere" / "eval.csv"])
    with pytest.raises(ValueError, match="no eval.csv"):
        ag.load_eval([])
    path = write_csv(episodes(), tmp_path / "eval.csv")
    with pytest.raises(ValueError, match="duplicate"):
        ag.load_eval([path, path])
    (tmp_path / "killed.csv").write_text("")
    with pytest.raises(ValueError, match="killed.csv: empty file"):
        ag.load_eval([tmp_path / "killed.csv"])
    odd = write_csv(episodes(condition="holdout"), tmp_path / "odd.csv")
    with pytest.raises(ValueError, match="odd.csv.*condition"):
        ag.load_eval([odd])


# --------------------------------------------------------------------------- robust statistics


def test_iqm_is_the_mean_of_the_middle_half():
    assert rb.iqm(np.array([1, 2, 3, 4, 5, 6, 7, 100.0])) == pytest.approx(4.5)


def test_bootstrap_ci_brackets_the_estimate_and_is_reproducible():
    x = np.array([0.1, 0.5, 0.6, 0.7, 0.9])
    est, low, high = rb.bootstrap_ci(x, reps=500, rng=np.random.default_rng(3))
    assert est == pytest.approx(0.6)  # trims one seed at each end
    assert low <= est <= high and low >= 0.1 and high <= 0.9
    assert rb.bootstrap_ci(x, reps=500, rng=np.random.default_rng(3)) == (est, low, high)
    assert rb.bootstrap_ci(np.full(5, 0.3), reps=50) == pytest.approx((0.3, 0.3, 0.3))


def test_probability_of_improvement_by_hand():
    # P(X>Y) + P(X=Y)/2 over seed pairs: {1,2} vs {1}: (0.5 + 1) / 2 = 0.75; per-task average.
    assert rb.probability_of_improvement([[1, 2]], [[1.5]], reps=10)[0] == pytest.approx(0.5)
    assert rb.probability_of_improvement([[1, 2]], [[1]], reps=10)[0] == pytest.approx(0.75)
    est, low, high = rb.probability_of_improvement([[1, 2], [5, 6]], [[1], [0, 1]], reps=200)
    assert est == pytest.approx((0.75 + 1.0) / 2)
    assert 0.5 <= low <= est <= high <= 1.0


def test_robust_stats_rows_per_bar_and_improvement_pooled_over_tasks():
    df = pd.concat([episodes(task=t, method=m, seed=s,
                             successes_per_checkpoint=(20 if m == "m3l" else 5) + s)
                    for t in ("insertion", "door") for m in ("m3l", "vision_only")
                    for s in range(5)])
    robust = rb.robust_stats(df, reps=100, seed=1)
    assert list(robust.columns) == ["condition", *rb.ROBUST_COLUMNS]
    iqm = robust.query("statistic == 'iqm' and metric == 'success' and task == 'door' "
                       "and method == 'm3l'").iloc[0]
    assert iqm["estimate"] == pytest.approx(22 / 25)  # middle three of (20..24)/25
    assert iqm["ci_low"] <= iqm["estimate"] <= iqm["ci_high"]
    poi = robust.query("statistic == 'poi' and metric == 'success'")
    assert poi[["method", "baseline"]].values.tolist() == [["m3l", "vision_only"]]
    assert poi["estimate"].iloc[0] == 1.0 and poi["ci_low"].iloc[0] == 1.0
    assert poi["task"].iloc[0] == "insertion+door" and poi["n_tasks"].iloc[0] == 2
    assert (robust["reps"] == 100).all()
    assert robust.equals(rb.robust_stats(df, reps=100, seed=1))


def test_write_robust(tmp_path):
    robust = rb.robust_stats(pd.concat([episodes(seed=s) for s in range(3)]), reps=20)
    assert rb.write_robust(robust, "smoke", tmp_path) == tmp_path / "smoke" / "robust.csv"


# --------------------------------------------------------------------------- learning curves


def log(steps, success, *, task="insertion", method="m3l", seed=0, **extra):
    return pd.DataFrame(dict(task=task, method=method, seed=seed, env_steps=steps,
                             success_rate=success, ep_return_mean=np.asarray(success) * 10,
                             **extra))


def test_learning_curves_interpolate_each_seed_then_average():
    logs = pd.concat([log([0, 50, 100], [0, 0.5, 1.0], seed=0),
                      log([0, 100], [0, 0], seed=1)])
    curves = cv.learning_curves(logs, bins=5).query("metric == 'success_rate'")
    assert curves["env_steps"].tolist() == [0, 25, 50, 75, 100]
    at25 = curves.iloc[1]
    assert at25["mean"] == pytest.approx(0.125)  # (0.25 + 0) / 2
    assert at25["se"] == pytest.approx(np.std([0.25, 0], ddof=1) / math.sqrt(2))
    assert curves["n_seeds"].tolist() == [2] * 5


def test_learning_curves_never_extrapolate_a_short_run():
    logs = pd.concat([log([0, 100], [0, 1.0], seed=0), log([0, 50], [0.2, 0.2], seed=1)])
    curves = cv.learning_curves(logs, bins=[0, 50, 100]).query("metric == 'success_rate'")
    assert curves["n_seeds"].tolist() == [2, 2, 1]
    assert curves["mean"].iloc[-1] == 1.0 and math.isnan(curves["se"].iloc[-1])


def test_area_under_curve_is_the_mean_level_over_the_common_span():
    logs = pd.concat([log([0, 100], [0, 1.0], seed=0), log([0, 25, 50], [1, 1, 1.0], seed=1)])
    auc = cv.area_under_curve(logs)
    # Common span [0, 50]: the ramp's mean there is 0.25.
    assert auc["auc"].tolist() == pytest.approx([0.25, 1.0])
    assert auc[["step_lo", "step_hi"]].values.tolist() == [[0, 50], [0, 50]]
    only_ramp = cv.area_under_curve(logs.query("seed == 0"), step_range=(50, 100))
    assert only_ramp["auc"].iloc[0] == pytest.approx(0.75)
    summary = cv.summarize_auc(auc)
    assert summary["auc_mean"].iloc[0] == pytest.approx(0.625)
    assert summary["n_seeds"].iloc[0] == 2


def log_file(*args, **kwargs):
    """A train_log.csv as m3l.runs.train writes it: the return is its episode_return column."""
    return log(*args, **kwargs).rename(columns={"ep_return_mean": "episode_return"})


def test_load_train_logs_finds_each_runs_identity(tmp_path):
    meta_run = tmp_path / "run_a"
    write_csv(log_file([0, 10], [0, 1]).drop(columns=["task", "method", "seed"])
              .assign(loss_mae=0.3), meta_run / "train_log.csv")
    given = {"task": "door", "method": "sequential", "seed": 3, "frame_stack": 4}
    with_columns = write_csv(log_file([0, 10], [0, 0], seed=1), tmp_path / "b" / "train_log.csv")
    bare = write_csv(log_file([0, 10], [1, 1]).drop(columns=["seed"]), tmp_path / "c" / "log.csv")

    df = ag.load_train_logs({meta_run: given, with_columns: {}, bare: {"seed": 7}})
    assert "loss_mae" not in df
    assert "episode_return" not in df and "ep_return_mean" in df  # the curves' name for it
    runs = df.drop_duplicates(["task", "method", "seed"])
    assert runs[["task", "method", "seed"]].values.tolist() == [
        ["door", "sequential", 3], ["insertion", "m3l", 1], ["insertion", "m3l", 7]]
    assert df["frame_stack"].isna().sum() == 4


def test_load_train_logs_errors_name_the_file(tmp_path):
    anonymous = write_csv(log_file([0], [0]).drop(columns=["seed"]), tmp_path / "x" / "train_log.csv")
    with pytest.raises(ValueError, match=r"x/train_log\.csv.*seed"):
        ag.load_train_logs([tmp_path / "x"])
    no_success = write_csv(log_file([0], [0]).drop(columns=["success_rate"]), tmp_path / "y.csv")
    with pytest.raises(ValueError, match=r"y\.csv.*'success_rate'"):
        ag.load_train_logs([no_success])
    with pytest.raises(FileNotFoundError):
        ag.load_train_logs([tmp_path / "z"])
    assert anonymous.exists()


def test_frame_stack_stays_an_integer_through_every_table():
    df = pd.concat([episodes(seed=s, frame_stack=k) for s in range(2) for k in (1, 4)])
    assert ag.summarize(df)["frame_stack"].tolist() == [1, 4]
    assert str(rb.robust_stats(df, reps=10)["frame_stack"].dtype) == "Int64"
    logs = pd.concat([log([0, 10], [0, 1], seed=s, frame_stack=k) for s in range(2)
                      for k in (1, 4)])
    assert str(cv.learning_curves(logs, bins=3)["frame_stack"].dtype) == "Int64"


def test_robust_stats_of_nothing_is_an_empty_table():
    out = rb.robust_stats(episodes().iloc[0:0], reps=10)
    assert out.empty and list(out.columns) == ["condition", *rb.ROBUST_COLUMNS]


# --------------------------------------------------------------------------- variants


def test_variants_differing_only_in_env_kwargs_get_their_own_rows(tmp_path):
    """Two rungs of a ladder (results/<exp>/insertion/m3l/<variant>/seed0) differ only in env
    kwargs: their rows carry the same task, method, seed and frame stack, so only the variant
    the report passes per file tells them apart."""
    runs = {"easy": (20, 5.0, [0, 0.5, 1.0]), "paper": (5, 1.0, [0, 0.1, 0.2])}
    evals, logs = {}, {}
    for variant, (k, ret, curve) in runs.items():
        run = tmp_path / "ladder" / "insertion" / "m3l" / variant / "seed0"
        evals[write_csv(episodes(successes_per_checkpoint=k, ret=ret, frame_stack=4), run / "eval.csv")] = \
            {"variant": variant}
        write_csv(log_file([0, 50, 100], curve).drop(columns=["task", "method", "seed"]), run / "train_log.csv")
        logs[run] = {"task": "insertion", "method": "m3l", "seed": 0, "frame_stack": 4, "variant": variant}
    with pytest.raises(ValueError, match="duplicate evaluation episodes"):
        ag.load_eval(list(evals))  # without the variant they are one run twice

    df = ag.load_eval(evals)
    summary = ag.summarize(df)
    assert list(summary.columns[:5]) == ["task", "method", "variant", "condition", "frame_stack"]
    assert summary["variant"].tolist() == ["easy", "paper"]
    assert summary["success_mean"].tolist() == pytest.approx([20 / 25, 5 / 25])
    assert summary["return_mean"].tolist() == pytest.approx([5.0, 1.0])
    assert (summary["n_seeds"] == 1).all() and (summary["n_episodes"] == 100).all()

    robust = rb.robust_stats(df, reps=20)
    assert list(robust.columns[:3]) == ["variant", "condition", "frame_stack"]
    mean = robust.query("statistic == 'mean' and metric == 'success'")
    assert dict(zip(mean["variant"], mean["estimate"])) == pytest.approx({"easy": 0.8, "paper": 0.2})

    train = ag.load_train_logs(logs)
    curves = cv.learning_curves(train, bins=3).query("metric == 'success_rate'")
    assert curves.groupby("variant")["mean"].apply(list).to_dict() == {
        "easy": pytest.approx([0, 0.5, 1.0]), "paper": pytest.approx([0, 0.1, 0.2])}
    auc = cv.area_under_curve(train)
    assert auc["variant"].tolist() == ["easy", "paper"]
    assert auc["auc"].tolist() == pytest.approx([0.5, 0.1])
    assert cv.summarize_auc(auc)["auc_mean"].tolist() == pytest.approx([0.5, 0.1])


def test_a_variant_free_run_gets_no_variant_column_in_any_table(tmp_path):
    paths = {write_csv(episodes(seed=s, frame_stack=4), tmp_path / f"s{s}" / "eval.csv"): {"variant": None}
             for s in range(2)}
    df = ag.load_eval(paths)  # an identity of None adds nothing
    logs = ag.load_train_logs({write_csv(log_file([0, 10], [0, 1], seed=s), tmp_path / f"s{s}" / "train_log.csv"):
                               {"frame_stack": 4, "variant": None} for s in range(2)})
    auc = cv.area_under_curve(logs)
    for table in (df, ag.summarize(df), rb.robust_stats(df, reps=10), logs,
                  cv.learning_curves(logs, bins=3), auc, cv.summarize_auc(auc)):
        assert "variant" not in table.columns


def test_a_variant_given_for_a_file_must_agree_with_its_rows(tmp_path):
    path = write_csv(episodes(variant="easy"), tmp_path / "eval.csv")
    assert ag.load_eval({path: {"variant": "easy"}})["variant"].unique().tolist() == ["easy"]
    with pytest.raises(ValueError, match=r"eval\.csv: column 'variant' disagrees"):
        ag.load_eval({path: {"variant": "paper"}})
