"""``formflight check`` as data: every condition of the paper, its numbers and its grade."""

import copy
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formflight.core.controller import closed_loop_matrix
from formflight.gains import solver_for
from formflight.scenario import load_spec, parse_document
from formflight.scenario.checks import MARGIN_CAP, check, robustness_margin, robustness_margins
from formflight.scenario.report import format_report

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PAPER = tomllib.loads((EXAMPLES / "paper.toml").read_text())


def _doc(**changes: Any) -> dict[str, Any]:
    doc = copy.deepcopy(PAPER)
    for dotted, value in changes.items():
        node = doc
        keys = dotted.split("__")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return doc


def _cond(report, words):
    (c,) = [c for c in report.conditions if words in c.name]
    return c


def test_paper_holds_everything_with_the_numbers():
    r = check(load_spec(EXAMPLES / "paper.toml"))
    assert r.status == 0
    assert all(c.ok for c in r.conditions)
    assert r.min_re_eig_H == pytest.approx(1.0)
    assert r.phi == 4 and r.q == 4
    np.testing.assert_allclose(r.alpha0, [0.0, 0.09, 0.0, 0.0], atol=1e-15)
    assert r.numbers_per_message == 7 and r.full_information_numbers == 16 + 12 + 4
    assert "s^4 + 0.09 s^2" in _cond(r, "minimal polynomial").detail
    assert "0 / 1 = 0" in _cond(r, "mu_alpha").detail
    assert "1 / 1 = 1" in _cond(r, "mu_zeta").detail
    for row in r.drones:
        assert row.rank_gamma == 3
        assert row.max_re_true is not None and row.max_re_true < 0
        assert row.margin is not None and row.margin > 1
    text = format_report(r)
    assert "Result: all conditions hold (exit 0)" in text
    assert "phi + 3 = 7" in text and "q^2 + 3q + q = 32" in text


def test_lemma1_gain_bounds():
    r = check(parse_document(_doc(gains__mu_zeta=0.5)))
    assert r.status == 1
    c = _cond(r, "mu_zeta")
    assert c.ok is False and c.drones == [1, 2, 3, 4, 5]
    assert "0.5 vs 1 / 1 = 1" in c.detail
    # a growing leader mode makes the mu_alpha bound bite
    leader = {"S0": [[0.1]], "W0": [[1.0], [0.0], [0.0]], "r0": [1.0]}
    r = check(parse_document(_doc(leader=leader, gains__mu_alpha=0.05)))
    c = _cond(r, "mu_alpha")
    assert c.ok is False and "0.1 / 1 = 0.1" in c.detail
    assert r.status == 1
    ok = check(parse_document(_doc(leader=leader, gains__mu_alpha=0.2)))
    assert _cond(ok, "mu_alpha").ok


def test_fragile_example_fails_the_true_closed_loop_for_drone_4():
    spec = load_spec(EXAMPLES / "fragile.toml")
    r = check(spec)
    assert r.status == 1
    c = _cond(r, "Hurwitz with the true")
    assert c.ok is False and c.drones == [4]
    row = r.drones[3]
    assert row.max_re_true is not None and row.max_re_true > 0
    assert row.margin is not None and 0 < row.margin < 1
    # the margin is where the loop stops being Hurwitz (Gamma_4 = 1 - 0.3 s)
    alpha0 = np.asarray(r.alpha0)
    _, K = solver_for(spec.E_nom[3], spec.Gamma_nom[3], spec.kappa[3])(alpha0)
    for s, hurwitz in ((0.99 * row.margin, True), (1.01 * row.margin, False)):
        M = closed_loop_matrix(
            K, alpha0, spec.E_nom[3] + s * spec.dE[3], spec.Gamma_nom[3] + s * spec.dGamma[3]
        )
        assert (np.linalg.eigvals(M).real.max() < 0) == hurwitz
    assert math.isinf(r.drones[0].margin)  # no uncertainty on drone 1
    assert "valid, but a sufficient condition fails (exit 1)" in format_report(r)


def test_standing_assumptions_give_status_2_and_the_rest_is_still_reported():
    r = check(parse_document(_doc(graph__edges=PAPER["graph"]["edges"][:4])))
    assert r.status == 2
    c = _cond(r, "Assumption 1")
    assert c.ok is False and c.drones == [4, 5]
    assert "drones 4, 5" in c.detail
    assert _cond(r, "mu_zeta").ok is None  # min Re eig(H) = 0: the bound is not defined

    r = check(parse_document(_doc(drones__Gamma_nom=[1.0, 0.0, 1.0, 1.0, 1.0])))
    assert r.status == 2
    assert _cond(r, "rank").drones == [2]
    assert r.drones[1].rank_gamma == 0 and r.drones[1].max_re_true is None
    assert r.drones[0].max_re_true is not None  # the other drones are still checked

    leader = {
        "S0": [[-0.2, 0.0], [0.0, 0.0]],
        "W0": [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]],
        "r0": [1.0, 1.0],
    }
    r = check(parse_document(_doc(leader=leader)))
    assert r.status == 2
    assert "-0.2" in _cond(r, "leader modes").detail
    assert "INVALID" in format_report(r)


def test_non_minimal_explicit_leader_is_noted():
    # a chain of three integrators of which r0 excites only two: x(t) = t needs degree 2
    leader = {
        "S0": [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]],
        "W0": [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        "r0": [0.0, 1.0, 0.0],
    }
    r = check(parse_document(_doc(leader=leader)), margins=False)
    assert r.phi == 3 and r.status == 0
    assert "needs only degree 2" in _cond(r, "minimal polynomial").detail


def test_robustness_margin_edge_cases():
    alpha0 = np.array([0.0, 0.09, 0.0, 0.0])
    E, G = -2.0 * np.eye(3), np.eye(3)
    _, K = solver_for(E, G, np.array(0.5))(alpha0)
    assert math.isinf(robustness_margin(K, alpha0, E, G, 0 * E, 0 * G))
    assert robustness_margin(K, alpha0, E, G, 0 * E, G) == MARGIN_CAP  # more gain: never fails
    m = robustness_margin(K, alpha0, E, G, 0 * E, -G)  # less gain
    assert 0 < m < 0.2
    _, K_bad = solver_for(E, G, np.array(0.01))(alpha0)
    if np.linalg.eigvals(closed_loop_matrix(K_bad, alpha0, E, G)).real.max() >= 0:
        assert robustness_margin(K_bad, alpha0, E, G, 0 * E, G) == 0.0


@pytest.mark.parametrize(
    ("name", "status"),
    [
        ("paper.toml", 0),
        ("helix-ring.toml", 0),
        ("grid-50.toml", 0),
        ("multitone-star-chain.yaml", 0),
        ("random-uncertainty.toml", 0),
        ("fragile.toml", 1),
    ],
)
def test_examples_status(name, status):
    r = check(load_spec(EXAMPLES / name), margins=name != "grid-50.toml")
    assert r.status == status, format_report(r)


def test_random_uncertainty_margins_are_finite_and_above_one():
    r = check(load_spec(EXAMPLES / "random-uncertainty.toml"))
    margins = [row.margin for row in r.drones]
    assert all(m is not None and m > 1 for m in margins)
    assert any(m is not None and m < MARGIN_CAP for m in margins)


def test_report_as_json():
    d = json.loads(check(load_spec(EXAMPLES / "fragile.toml")).to_json())
    assert d["status"] == 1
    assert d["drones"][0]["margin"] == "inf"
    assert {c["grade"] for c in d["conditions"]} == {"standing", "sufficient", "info"}


def _margin_one_by_one(K, alpha0, E, G, dE, dG, cap=MARGIN_CAP, scan=160, rtol=1e-4):
    """The margin search written plainly for one drone: scan, then bisect."""

    def ok(t):
        M = closed_loop_matrix(K, alpha0, E + t * dE, G + t * dG)
        return np.linalg.eigvals(M).real.max() < -1e-9 * max(1.0, np.abs(M).max())

    if not ok(0.0):
        return 0.0
    if not (dE.any() or dG.any()):
        return math.inf
    ts = np.sort(np.concatenate([np.geomspace(1e-3, cap, scan), [1.0]]))
    bad = [t for t in ts if not ok(t)]
    if not bad:
        return cap
    hi = bad[0]
    lo = max([0.0] + [t for t in ts if t < hi])
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def test_batched_margins_match_the_plain_search():
    rng = np.random.default_rng(5)
    alpha0 = np.array([0.0, 0.09, 0.0, 0.0])
    U = 12
    E = -2.0 * np.eye(3) + 0.3 * rng.standard_normal((U, 3, 3))
    G = np.eye(3) + 0.2 * rng.standard_normal((U, 3, 3))
    dE = rng.standard_normal((U, 3, 3)) * rng.choice([0.0, 1.0, 5.0], (U, 1, 1))
    dG = rng.standard_normal((U, 3, 3)) * rng.choice([0.0, 0.3, 1.0], (U, 1, 1))
    kappa = rng.choice([0.01, 0.5, 2.0], U)
    K = np.stack([solver_for(E[u], G[u], np.array(kappa[u]))(alpha0)[1] for u in range(U)])
    batched = robustness_margins(K, alpha0, E, G, dE, dG)
    plain = [_margin_one_by_one(K[u], alpha0, E[u], G[u], dE[u], dG[u]) for u in range(U)]
    # same scan, same bisection: equal up to the bisection's own tolerance
    np.testing.assert_allclose(batched, plain, rtol=2e-4)
    kinds = {0.0 if m == 0 else math.inf if math.isinf(m) else 1.0 for m in plain}
    assert len(kinds) >= 2  # the draw covers more than one branch of the search


def test_drone_numbers_follow_relabelling_and_are_shared_by_drones_alike():
    doc = _doc()
    doc["graph"] = {"generator": "chain", "leader_to": [1]}
    doc["drones"]["count"] = 6
    doc["formation"] = {"shape": "line"}
    doc["drones"]["p_init"] = {"shape": "line", "spacing": 3.0}
    doc["drones"]["dE"] = [1.0, 2.0, 1.0, 3.0, 2.0, 1.0]  # three distinct drones
    doc["drones"]["dGamma"] = 0.5
    r = check(parse_document(doc))
    rows = {row.drone: row for row in r.drones}
    for a, b in ((1, 3), (1, 6), (2, 5)):
        assert rows[a].max_re_true == rows[b].max_re_true and rows[a].margin == rows[b].margin
    assert rows[1].max_re_true != rows[2].max_re_true
    perm = [4, 2, 6, 1, 3, 5]  # drone k of the relabelled file is drone perm[k-1] here
    doc2 = copy.deepcopy(doc)
    doc2["drones"]["dE"] = [doc["drones"]["dE"][p - 1] for p in perm]
    r2 = check(parse_document(doc2))
    for k, p in enumerate(perm, start=1):
        assert r2.drones[k - 1].margin == rows[p].margin
        assert r2.drones[k - 1].max_re_nominal == rows[p].max_re_nominal


def test_margins_skipped_beyond_the_work_bound_with_a_note():
    doc = _doc()
    doc["graph"] = {"generator": "chain", "leader_to": [1]}
    n = 450
    doc["drones"].update(
        count=n,
        dE={"distribution": "uniform", "low": -0.5, "high": 0.5, "seed": 3},
        dGamma=0.0,
        p_init={"shape": "grid"},
    )
    doc["formation"] = {"shape": "grid"}
    r = check(parse_document(doc), margins=None)
    assert r.margins_note and "--all-margins" in r.margins_note
    assert all(row.margin is None for row in r.drones)
    assert all(row.max_re_true is not None for row in r.drones)
    assert "--all-margins" in format_report(r)
