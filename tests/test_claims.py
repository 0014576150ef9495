"""Claim verdicts on constructed cases: supported, not supported, and each inconclusive path."""


import numpy as np
import pandas as pd
import pytest

from m3l.tables import aggregate as ag
from m3l.tables import claims as cl
from m3l.tables import robust as rb
from m3l.tables.claims import INCONCLUSIVE, NOT_SUPPORTED, SUPPORTED, Estimate

TASKS = ("insertion", "door", "hand")


def summary(values, condition="test"):
    """values: {(task, method): (mean, se[, n_seeds])} -> a summarize()-shaped frame."""
    rows = [{"task": t, "method": m, "condition": condition,
             "n_seeds": v[2] if len(v) > 2 else 5, "success_mean": v[0], "success_se": v[1]}
            for (t, m), v in values.items()]
    return pd.DataFrame(rows)


def by_id(claims):
    return {c.id: c for c in cl.flatten(claims)}


# --------------------------------------------------------------------------- the rule


@pytest.mark.parametrize("a, b, verdict", [
    (Estimate("A", 0.8, 0.05, 5), Estimate("B", 0.3, 0.05, 5), SUPPORTED),
    (Estimate("A", 0.3, 0.05, 5), Estimate("B", 0.8, 0.05, 5), NOT_SUPPORTED),
    # |d| = 0.05 < pooled s.e. sqrt(2) * 0.05 = 0.071
    (Estimate("A", 0.55, 0.05, 5), Estimate("B", 0.5, 0.05, 5), INCONCLUSIVE),
    (Estimate("A", 0.9, float("nan"), 1), Estimate("B", 0.1, 0.01, 5), INCONCLUSIVE),
    (None, Estimate("B", 0.1, 0.01, 5), INCONCLUSIVE),
    # Deterministic outcomes: zero s.e. and a real difference is decisive ...
    (Estimate("A", 1.0, 0.0, 5), Estimate("B", 0.0, 0.0, 5), SUPPORTED),
    # ... but float noise is not.
    (Estimate("A", 0.5 + 1e-15, 0.0, 5), Estimate("B", 0.5, 0.0, 5), INCONCLUSIVE),
])
def test_compare(a, b, verdict):
    assert cl.compare(a, b)[0] == verdict


def test_overlapping_robust_intervals_downgrade_a_clear_mean_difference():
    a = Estimate("A", 0.8, 0.05, 5, ci=(0.5, 0.9))
    b = Estimate("B", 0.6, 0.05, 5, ci=(0.4, 0.7))
    verdict, numbers = cl.compare(a, b)
    assert verdict == INCONCLUSIVE and "CIs overlap" in numbers
    assert cl.compare(a, Estimate("B", 0.6, 0.05, 5, ci=(0.4, 0.45)))[0] == SUPPORTED


def test_missing_side_is_named():
    verdict, numbers = cl.compare(Estimate("m3l", 0.5, 0.1, 5), None, ("m3l", "vision_only"))
    assert verdict == INCONCLUSIVE and "no data for vision_only" in numbers


def test_combine():
    assert cl.combine([SUPPORTED] * 3) == SUPPORTED
    assert cl.combine([SUPPORTED, INCONCLUSIVE, NOT_SUPPORTED]) == NOT_SUPPORTED
    assert cl.combine([SUPPORTED, INCONCLUSIVE]) == INCONCLUSIVE
    assert cl.combine([]) == INCONCLUSIVE


# --------------------------------------------------------------------------- claims a-c


def paper_like():
    """Numbers shaped like the paper's Fig. 5: M3L > vision policy > vision only, sequential
    weak on door only."""
    values = {}
    for t in TASKS:
        values[(t, "m3l")] = (0.85, 0.03)
        values[(t, "m3l_vision_policy")] = (0.7, 0.04)
        values[(t, "vision_only")] = (0.4, 0.05)
        values[(t, "sequential")] = (0.3 if t == "door" else 0.83, 0.05)
        values[(t, "end_to_end")] = (0.6, 0.05)
    return values


def test_paper_like_numbers_support_claims_a_b_c():
    claims = by_id(cl.check_claims(summary(paper_like())))
    assert [claims[c].verdict for c in "abc"] == [SUPPORTED] * 3
    assert claims["a.door"].verdict == SUPPORTED
    assert "3/3 tasks supported" in claims["a"].numbers
    assert "m3l 0.85 ± 0.03 (n=5)" in claims["a.hand"].numbers


def test_one_reversed_task_makes_claim_a_not_supported():
    values = paper_like()
    values[("hand", "vision_only")] = (0.95, 0.02)
    claims = by_id(cl.check_claims(summary(values)))
    assert claims["a"].verdict == NOT_SUPPORTED
    assert claims["a.hand"].verdict == NOT_SUPPORTED
    assert claims["a.insertion"].verdict == SUPPORTED


def test_missing_task_close_call_and_single_seed_are_inconclusive():
    values = paper_like()
    del values[("hand", "vision_only")]  # smoke run without that method
    values[("door", "m3l_vision_policy")] = (0.42, 0.05)  # within pooled s.e. of 0.4
    values[("insertion", "sequential")] = (0.2, float("nan"), 1)
    claims = by_id(cl.check_claims(summary(values)))
    assert claims["a"].verdict == INCONCLUSIVE
    assert "no data for vision_only" in claims["a.hand"].numbers
    assert claims["b.door"].verdict == INCONCLUSIVE
    assert claims["b"].verdict == INCONCLUSIVE
    assert claims["c"].verdict == SUPPORTED  # door only: the insertion seed is irrelevant


def test_claims_only_read_the_test_condition():
    train = summary({k: (1 - v[0], v[1]) for k, v in paper_like().items()}, "train")
    claims = by_id(cl.check_claims(pd.concat([summary(paper_like()), train])))
    assert claims["a"].verdict == SUPPORTED


def test_nothing_at_all_gives_inconclusive_claims_not_errors():
    claims = cl.check_claims(None)
    assert [c.verdict for c in claims] == [INCONCLUSIVE] * 5


# --------------------------------------------------------------------------- claims d, e


def auc_rows(values, metric="success_rate", **extra):
    """values: {(task, method): per-seed AUCs} -> an area_under_curve()-shaped frame."""
    return pd.DataFrame([dict(task=t, method=m, seed=s, metric=metric, auc=a, **extra)
                         for (t, m), aucs in values.items() for s, a in enumerate(aucs)])


def test_sample_efficiency_claim_from_per_seed_auc():
    good = {(t, m): [0.5, 0.55, 0.6] for t in TASKS for m in cl.REPRESENTATION_METHODS}
    base = {(t, "end_to_end"): [0.1, 0.15, 0.2] for t in TASKS}
    claims = by_id(cl.check_claims(None, auc=auc_rows({**good, **base})))
    assert claims["d"].verdict == SUPPORTED
    assert "12/12" in claims["d"].numbers
    slow = {**good, **base, ("door", "sequential"): [0.0, 0.05, 0.1]}
    claims = by_id(cl.check_claims(None, auc=auc_rows(slow)))
    assert claims["d.door.sequential"].verdict == NOT_SUPPORTED
    assert claims["d"].verdict == NOT_SUPPORTED


def test_frame_stack_claim_by_auc():
    rows = pd.concat([auc_rows({("insertion", "m3l"): [0.6, 0.7, 0.65]}, frame_stack=4),
                      auc_rows({("insertion", "m3l"): [0.3, 0.35, 0.4]}, frame_stack=1)])
    claims = by_id(cl.check_claims(None, frame_stack_auc=rows))
    assert claims["e"].verdict == SUPPORTED and "k=4" in claims["e"].numbers
    only_four = rows[rows["frame_stack"] == 4]
    claims = by_id(cl.check_claims(None, frame_stack_auc=only_four))
    assert claims["e"].verdict == INCONCLUSIVE and "no data for k=1" in claims["e"].numbers


def test_frame_stack_claim_falls_back_to_final_success():
    fs = pd.concat([summary({("insertion", "m3l"): (0.5, 0.05)}, "train").assign(frame_stack=4),
                    summary({("insertion", "m3l"): (0.8, 0.05)}, "train").assign(frame_stack=1)])
    claims = by_id(cl.check_claims(None, frame_stack_summary=fs))
    assert claims["e"].verdict == NOT_SUPPORTED
    assert "final success" in claims["e"].statistic


def test_variants_are_checked_apart_never_pooled():
    """A ladder: variants differing only in env settings are separate settings; each gets its
    own claims, and the frame-stack ablation's variants (its k values) stay one claim (e)."""
    easy = summary(paper_like()).assign(variant="easy")
    hard_values = {k: (0.1, 0.02) if k[1] == "m3l" else v for k, v in paper_like().items()}
    hard = summary(hard_values).assign(variant="hard")
    claims = by_id(cl.check_claims(pd.concat([easy, hard])))
    assert "a" not in claims
    assert claims["a[easy]"].verdict == SUPPORTED and claims["a[hard]"].verdict == NOT_SUPPORTED
    assert claims["a[hard].door"].statement == "m3l > vision_only on door (variant hard)"
    assert "m3l 0.1 ± 0.02" in claims["a[hard].door"].numbers

    ablation = pd.concat([auc_rows({("insertion", "m3l"): [0.6, 0.7, 0.65]}, frame_stack=4, variant="k4"),
                          auc_rows({("insertion", "m3l"): [0.3, 0.35, 0.4]}, frame_stack=1, variant="k1")])
    claims = by_id(cl.check_claims(None, frame_stack_auc=ablation))
    assert claims["e"].verdict == SUPPORTED
    ladder = pd.concat([auc_rows({("insertion", "m3l"): [0.6, 0.7]}, frame_stack=4, variant=v)
                        for v in ("easy", "hard")])
    claims = by_id(cl.check_claims(None, frame_stack_auc=ladder))
    assert "e" not in claims and "no data for k=1" in claims["e[hard]"].numbers


def test_variant_claims_are_bold_even_with_a_dot_in_the_name(tmp_path):
    claims = cl.check_claims(pd.concat([summary(paper_like()).assign(variant=v) for v in ("v1.5", "v2")]))
    text = cl.write_claims_md(claims, tmp_path / "claims.md").read_text()
    assert "| a[v1.5] | M3L generalizes better than vision_only on every task (variant v1.5) |" in text
    assert text.count("| **supported** |") == 6  # a, b, c in each variant
    assert "| a[v1.5].door |" in text and "| a[v1.5].door | m3l > vision_only on door (variant v1.5) " \
        "| test success | m3l 0.85" in text


# --------------------------------------------------------------------------- end to end + md


def eval_rows(task, method, seed, p):
    k = round(p * 25)
    return pd.DataFrame([dict(task=task, method=method, seed=seed, checkpoint_step=c,
                              condition="test", episode=e, success=e < k, length=50,
                              **{"return": float(e < k)})
                         for c in range(4) for e in range(25)])


def test_claims_from_episode_rows_with_robust_intervals(tmp_path):
    rng = np.random.default_rng(0)
    level = {"m3l": 0.9, "vision_only": 0.2, "m3l_vision_policy": 0.6, "sequential": 0.5}
    df = pd.concat([eval_rows(t, m, s, float(np.clip(p + rng.normal(0, 0.04), 0, 1)))
                    for t in TASKS for m, p in level.items() for s in range(5)])
    robust = rb.robust_stats(df, reps=200)
    claims = cl.check_claims(ag.summarize(df), robust)
    found = by_id(claims)
    assert found["a"].verdict == SUPPORTED and found["b"].verdict == SUPPORTED
    assert "IQM CI" in found["a.door"].numbers
    assert "P(m3l > vision_only) = 1" in found["a"].numbers

    path = cl.write_claims_md(claims, tmp_path / "claims.md")
    text = path.read_text()
    assert "| id | claim | statistic | numbers | verdict |" in text
    assert text.count("\n| ") == len(cl.flatten(claims)) + 1  # rows + header
    assert "| **supported** |" in text and "Rule:" in text


def test_pipes_in_text_do_not_break_the_table(tmp_path):
    claim = cl.Claim("x", "a | b", "s", INCONCLUSIVE, "n")
    text = cl.write_claims_md([claim], tmp_path / "c.md").read_text()
    assert "a \\| b" in text
